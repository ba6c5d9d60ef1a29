"""Reading a session's Rerun recording back (``process --rrd`` and ``live --save`` write
them through :class:`~kerchief.sinks.rerun_sink.RerunSink`): :func:`read_rrd` uses Rerun's
own reader (``rerun.chunk.RrdReader``)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.errors import DataError, SessionError


# -- reading back ------------------------------------------------------------------------
def read_rrd(path: str | os.PathLike) -> dict[str, list[Any]]:
    """Chunks of the first recording in a ``.rrd``, grouped by entity path (no leading '/')."""
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise SessionError(f"{path}: no such recording")
    try:
        with warnings.catch_warnings():  # "no footer" is reported below as unreadable
            warnings.simplefilter("ignore")
            stream = RrdReader(path).stream()
        by_entity: dict[str, list[Any]] = {}
        for chunk in stream:
            by_entity.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk)
    except (ValueError, OSError, RuntimeError) as exc:
        raise DataError(f"{path}: not a readable Rerun recording ({exc})") from exc
    return by_entity


def rrd_column(chunks: list[Any], component: str, timeline: str = "frame") -> pd.DataFrame:
    """One component of one entity as a table (time, value), sorted by ``timeline``."""
    parts = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if component not in batch.schema.names or timeline not in batch.schema.names:
            continue
        t = batch.column(timeline).to_numpy(zero_copy_only=False)
        parts.append(pd.DataFrame({timeline: t, "value": batch.column(component).to_pylist()}))
    if not parts:
        return pd.DataFrame({timeline: [], "value": []})
    return pd.concat(parts, ignore_index=True).sort_values(timeline, kind="stable")


def rrd_scalars(chunks: list[Any]) -> pd.Series:
    """A scalar series logged with ``rr.Scalars``, indexed by frame."""
    df = rrd_column(chunks, "Scalars:scalars")
    values = [
        np.nan if v is None else float(v[0] if isinstance(v, list) else v) for v in df["value"]
    ]
    return pd.Series(values, index=df["frame"].astype(np.int64).to_numpy(), name="value")
