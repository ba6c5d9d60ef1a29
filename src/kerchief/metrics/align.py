"""Signal alignment at frame times: one function per kind of signal.

Continuous signals (encoders, commands) are interpolated; events (discrete samples such as
simulator states) take the nearest one within a tolerance.
"""

from __future__ import annotations

import math

import numpy as np

from kerchief.errors import DataError


def align_continuous(
    t_ns: np.ndarray,
    values: np.ndarray,
    frame_t_ns: np.ndarray,
    max_gap_ns: int | None = None,
    hold_ns: int = 0,
) -> np.ndarray:
    """Linearly interpolate a sampled signal at frame times.

    NaN where a frame lies outside the signal's time span or between two samples more
    than ``max_gap_ns`` apart (a dropped stretch must not be bridged silently). A frame up
    to ``hold_ns`` after the newest sample gets that sample's value (live use: the newest
    encoder frame may be a few ms older than the camera frame).
    ``values`` is (n,) or (n, k); the result is (m,) or (m, k).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    ft = np.asarray(frame_t_ns, dtype=np.int64)
    if len(t) != len(v):
        raise DataError(f"signal has {len(t)} timestamps but {len(v)} values")
    if len(t) == 0:
        return np.full((len(ft),) + v.shape[1:], np.nan)
    if np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    base = t[0]
    tx, fx = (t - base).astype(np.float64), (ft - base).astype(np.float64)
    cols = v.reshape(len(v), -1)
    out = np.column_stack([np.interp(fx, tx, cols[:, j]) for j in range(cols.shape[1])])
    bad = (ft < t[0]) | (ft > t[-1] + max(int(hold_ns), 0))
    if max_gap_ns is not None and len(t) > 1:
        k = np.clip(np.searchsorted(t, ft, side="right"), 1, len(t) - 1)
        bad |= (t[k] - t[k - 1] > max_gap_ns) & ~np.isin(ft, t)
    out[bad] = np.nan
    return out.reshape((len(ft),) + v.shape[1:])


def align_events(event_t_ns: np.ndarray, frame_t_ns: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """For each frame, the index of the nearest event within ``tolerance_ns``, else -1."""
    e = np.asarray(event_t_ns, dtype=np.int64)
    ft = np.asarray(frame_t_ns, dtype=np.int64)
    out = np.full(len(ft), -1, dtype=np.int64)
    if len(e) == 0:
        return out
    order = np.argsort(e, kind="stable")
    es = e[order]
    k = np.clip(np.searchsorted(es, ft), 1, max(len(es) - 1, 1))
    lo = np.clip(k - 1, 0, len(es) - 1)
    hi = np.clip(k, 0, len(es) - 1)
    pick = np.where(np.abs(es[hi] - ft) < np.abs(es[lo] - ft), hi, lo)
    ok = np.abs(es[pick] - ft) <= tolerance_ns
    out[ok] = order[pick[ok]]
    return out


def interpolate_pair(
    t0_ns: int, v0: float, t1_ns: int, v1: float, t_ns: int, *, angle: bool = False
) -> float:
    """The value at ``t_ns`` on the line between two samples (t0 <= t <= t1, t0 < t1).

    ``angle``: phase-like values (rad) are unwrapped from the first sample to the second
    (the short way round) and the result wrapped back to [-pi, pi]. Local, so the value
    depends only on the two samples: live and batch, fed the same samples, agree exactly.
    """
    if t_ns == t0_ns:
        return math.remainder(v0, 2 * math.pi) if angle else v0
    if t_ns == t1_ns:
        return math.remainder(v1, 2 * math.pi) if angle else v1
    w = (t_ns - t0_ns) / (t1_ns - t0_ns)
    if angle:
        step = math.remainder(v1 - v0, 2 * math.pi) if math.isfinite(v1 - v0) else math.nan
        return math.remainder(v0 + w * step, 2 * math.pi)
    return v0 + w * (v1 - v0)
