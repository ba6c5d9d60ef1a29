"""Can the sessions determine each fitted parameter? Checks of ``kerchief sim fit``.

Three signs that a parameter is not identified, each reported by name in fit.json:

- ``at_bound``: the value or its interval reaches an end of the searched range (the data
  push it outside what was searched, or do not hold it inside);
- ``flat_profile``: moving the parameter over its whole range (the others at the optimum,
  the nuisance gain re-solved) raises the RMSE by less than ``FLAT_RMSE_RISE`` of itself;
- ``correlated``: across the bootstrap refits it moves with another fitted parameter
  (|Pearson r| of the scaled values above ``STRONG_CORRELATION``), so only a combination
  of the two is determined.

- ``few_resamples``: fewer than ``MIN_DISTINCT_RESAMPLES`` distinct bootstrap replicates
  (e.g. ``--bootstrap 3``): too few to bound the parameter, or to correlate it with another
  (two points always correlate perfectly).

A parameter with any sign gets its whole searched range as its interval: the sessions
cannot narrow it, and the other parameters' intervals come from the joint bootstrap (every
replicate refits all of them and the gain), so they carry its freedom.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from kerchief.modelling.fit_space import ParamSpec

FLAT_RMSE_RISE = 0.05  # relative rise of the RMSE over the range below which it is flat
STRONG_CORRELATION = 0.9
BOUND_MARGIN = 0.02  # scaled distance from a range end that counts as "at the bound"
PROFILE_POINTS = 7
MIN_DISTINCT_RESAMPLES = 5


def profile_points(specs: Sequence[ParamSpec], value: np.ndarray) -> list[np.ndarray]:
    """Candidates that move one parameter at a time over its range, the others at ``value``
    (``PROFILE_POINTS`` per parameter, evenly spaced in scaled coordinates)."""
    cands = []
    for j, spec in enumerate(specs):
        for u in np.linspace(0.0, 1.0, PROFILE_POINTS):
            c = np.array(value, dtype=float)
            c[j] = spec.value(float(u))
            cands.append(c)
    return cands


def identifiability(
    specs: Sequence[ParamSpec],
    value: np.ndarray,
    intervals: Sequence[tuple[float, float]],
    boots: np.ndarray,
    profile_rmse: np.ndarray,
    best_rmse: float,
    distinct_resamples: int | None = None,
) -> dict[str, dict]:
    """Per parameter {identified, reasons, profile_rmse_rise, correlation}; ``boots``
    (replicates, params) bootstrap values, ``profile_rmse`` (params, PROFILE_POINTS);
    ``distinct_resamples`` (default: the distinct rows of ``boots``) the resamples behind
    them. A correlation needs 3 distinct replicate values at least."""
    scaled = np.array([[s.scaled(v) for s, v in zip(specs, row, strict=True)] for row in boots])
    scaled = scaled.reshape(len(boots), len(specs))
    points = len(np.unique(scaled, axis=0)) if len(scaled) else 0
    distinct = points if distinct_resamples is None else distinct_resamples
    out = {}
    for j, spec in enumerate(specs):
        reasons = []
        u = [spec.scaled(value[j]), spec.scaled(intervals[j][0]), spec.scaled(intervals[j][1])]
        if min(u) <= BOUND_MARGIN or max(u) >= 1.0 - BOUND_MARGIN:
            reasons.append("at_bound")
        prof = profile_rmse[j]
        finite = prof[np.isfinite(prof)]
        rise = float(finite.max() / best_rmse - 1.0) if finite.size and best_rmse > 0 else math.inf
        if rise < FLAT_RMSE_RISE:
            reasons.append("flat_profile")
        if distinct < MIN_DISTINCT_RESAMPLES:
            reasons.append("few_resamples")
        corr = {}
        for k, other in enumerate(specs):
            if k == j or points < 3:
                continue
            a, b = scaled[:, j], scaled[:, k]
            if a.std() > 0 and b.std() > 0:
                r = float(np.corrcoef(a, b)[0, 1])
                corr[other.name] = r
                if abs(r) > STRONG_CORRELATION:
                    reasons.append(f"correlated with {other.name}")
        out[spec.name] = {
            "identified": not reasons,
            "reasons": reasons,
            "profile_rmse_rise": rise,
            "profile_rmse": [float(x) for x in prof],
            "correlation": corr,
        }
    return out


def eta_say(say: Callable[[str], None], total: int) -> Callable[[int, str], None]:
    """``step(done, label)``: ``say`` with the estimated time left after ``done`` of
    ``total`` equal steps (from the mean time per step so far)."""
    import time

    t0 = time.perf_counter()

    def step(done: int, label: str) -> None:
        if done <= 0:
            say(f"{label} (time left unknown yet)")
            return
        left = (time.perf_counter() - t0) / done * max(total - done, 0)
        say(f"{label}, about {_duration(left)} left")

    return step


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"
