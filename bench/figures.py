"""The one bench output: each bench script records its headline figures here, and
``bench/run_all.py`` writes them, with the load average, to ``out/bench/results.json``.

A figure a bench could not measure (a library or a data file absent) is recorded as ``None``
with the reason under ``<key>_skipped``; docs/performance.md says what each key means.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

# the keys results.json always carries (None where not measured), issue 23
KEYS = ("registration_ms", "rs_align_ms", "decode_fps", "segment_measure_ratio", "whole_ratio",
        "rss_ratio", "rollout_10s_ms", "batch_rollout_ms_per_core", "floquet_ms", "live_p95_ms",
        "live_dropped", "sim_fit_s", "load_avg")  # fmt: skip
FIGURES: dict[str, Any] = {}
# the bench that measures each key: named in the reason when a key is left unmeasured
SOURCE = {"registration_ms": "bench_registration", "rs_align_ms": "bench_registration",
          "decode_fps": "bench_pipeline", "segment_measure_ratio": "bench_pipeline",
          "whole_ratio": "bench_pipeline", "rss_ratio": "bench_pipeline",
          "rollout_10s_ms": "bench_sim", "batch_rollout_ms_per_core": "bench_sim",
          "floquet_ms": "bench_sim", "live_p95_ms": "bench_live", "live_dropped": "bench_live",
          "sim_fit_s": "bench_sim_fit"}  # fmt: skip


def record(**figures: Any) -> None:
    """Keep ``figures`` (flat: numbers, strings or None) for results.json."""
    FIGURES.update(figures)


def skipped(reason: str, *keys: str) -> None:
    """``keys`` could not be measured: None, and the reason beside each."""
    for key in keys:
        FIGURES[key] = None
        FIGURES[f"{key}_skipped"] = reason


def load_avg() -> float:
    """The 1-minute load average now (timings on a shared box move with it)."""
    return float(os.getloadavg()[0])


class Steal:
    """The share of this VM's CPU time the hypervisor gave to others (``steal`` in
    /proc/stat) from creation to :meth:`fraction`: on a shared host a two-thread stage loses
    more to it than a one-thread baseline, so ratios are read beside it. None where
    /proc/stat is not there."""

    def __init__(self) -> None:
        self._start = self._ticks()

    @staticmethod
    def _ticks() -> tuple[int, int] | None:
        try:
            fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
        except OSError:
            return None
        values = [int(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
        return (values[7], sum(values)) if len(values) == 8 else None

    def fraction(self) -> float | None:
        now = self._ticks()
        if now is None or self._start is None or now[1] <= self._start[1]:
            return None
        return (now[0] - self._start[0]) / (now[1] - self._start[1])


def write(path: Path, merge: bool = False) -> Path:
    """results.json: every key in :data:`KEYS` (None if no bench recorded it), then the rest;
    ``merge`` (a partial run) keeps what the file held for figures not measured now."""
    import json

    from kerchief.fileio.atomic import atomic_write_json

    old = json.loads(path.read_text()) if merge and path.is_file() else {}
    out = {key: old.get(key) for key in KEYS}
    out.update(old)
    out.update(FIGURES)
    out["load_avg"] = load_avg()
    for key, bench in SOURCE.items():  # null always comes with its reason, a value never
        if out.get(key) is not None:
            out.pop(f"{key}_skipped", None)
        elif not out.get(f"{key}_skipped"):
            out[f"{key}_skipped"] = f"not measured: {bench} did not run or did not finish"
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_json(path, out)
