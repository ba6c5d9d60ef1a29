"""The simulator model a session is compared with: the reference scene, or a fit.

:func:`sim_model` turns ``--sim-params`` (a ``fit.json`` path or its object) into the
checked parameter values that :class:`~kerchief.stage.options.ProcessOptions` carries
(and hashes), so the resumability hash follows the model, not the file's name.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from kerchief.errors import ConfigError
from kerchief.fileio.safe_io import escaped, parse_json, read_input
from kerchief.sim import SimParams


def sim_model(value: Any) -> dict:
    """A fit (fit.json path, its object, or this function's own output) as the model the
    pipeline runs: ``{"source": path or None, "params": {NAME: value}}``, checked against
    :class:`SimParams` (unknown names and refused values fail here, by name)."""
    if isinstance(value, (str, Path)):
        source = str(value)
        shown = f"--sim-params {escaped(source)}"
        data = parse_json(read_input(Path(value), "sim-params file"), shown)
    elif isinstance(value, dict):
        source, data = value.get("source"), value
    else:
        raise ConfigError(f"--sim-params takes a fit.json path or its object, got {value!r}")
    params = data.get("params") if isinstance(data, dict) else None
    if not isinstance(params, dict) or not params:
        raise ConfigError('--sim-params: a fit.json needs {"params": {NAME: {"value": v}}}')
    changes: dict[str, Any] = dict(data.get("fixed") or {})
    for name, entry in params.items():
        v = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"--sim-params: {name}={v} is not finite")
        changes[name] = v
    checked = SimParams().with_(**changes)  # unknown names, wrong types, unstable steps
    return {"source": source, "params": {n: getattr(checked, n) for n in sorted(changes)}}


def session_sim_params(manifest: Any, model: dict | None = None) -> SimParams:
    """The reference scene with the session's cloth size, or a fitted ``model``
    (:func:`sim_model`'s output) on it: what process, live and ``sim fit`` simulate."""
    base = SimParams(tip_radius_m=float(manifest.handkerchief.tip_radius_m))
    return base.with_(**model["params"]) if model else base
