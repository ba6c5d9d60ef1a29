"""Measures over an unfolding time series: steady-state window, its mean and CV, t90.

Series are arrays of equal length: integer nanosecond timestamps (increasing) and
values (NaN marks a flagged frame and is ignored, never treated as zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kerchief.errors import DataError

NS_PER_S = 1_000_000_000


def median_of_few(values) -> float:
    """``float(np.median(values))`` of a few values (an ensemble's members, a track's
    recent areas), the same number (NaN if any is; an even count's middle two as NumPy
    takes them, (a + b) / 2) without NumPy's per-call overhead."""
    s = sorted(values)
    if any(v != v for v in s):
        return math.nan
    k = len(s) // 2
    return float(s[k]) if len(s) % 2 else float((s[k - 1] + s[k]) / 2)


@dataclass(frozen=True)
class SteadyState:
    """The steady part of a series: indices ``[start_index, end_index]`` inclusive.

    ``found`` is False (and the statistics NaN) when no suffix of at least the minimum
    duration keeps its rolling mean within the tolerance.
    """

    found: bool
    start_index: int
    end_index: int
    start_t_ns: int
    end_t_ns: int
    mean: float
    cv: float
    n_samples: int


def _check_series(t_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_ns)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or v.ndim != 1 or t.shape != v.shape:
        raise DataError(
            f"t_ns and values must be 1-D arrays of equal length, got {t.shape} and {v.shape}"
        )
    if not np.issubdtype(t.dtype, np.integer):
        raise DataError(f"t_ns must be integer nanoseconds, got dtype {t.dtype}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise DataError("t_ns must be strictly increasing")
    return t.astype(np.int64), v


def mean_and_cv(values: np.ndarray) -> tuple[float, float]:
    """Mean and coefficient of variation (population std / mean) of the finite values."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    mean = float(np.mean(v))
    cv = float(np.std(v) / abs(mean)) if mean != 0 else float("nan")
    return mean, cv


def _rolling_mean(t: np.ndarray, v: np.ndarray, window_ns: int) -> np.ndarray:
    """Trailing mean over ``(t - window, t]`` of finite values; NaN where the window is
    not yet full (it starts before the first sample) or holds no finite value."""
    finite = np.isfinite(v)
    csum = np.concatenate([[0.0], np.cumsum(np.where(finite, v, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(finite)])
    first = np.searchsorted(t, t - window_ns, side="right")
    total = csum[1:] - csum[first]
    count = ccount[1:] - ccount[first]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    mean[(count == 0) | (t - window_ns < t[0])] = np.nan
    return mean


def detect_steady_state(
    t_ns: np.ndarray,
    values: np.ndarray,
    window_s: float = 1.0,
    tolerance: float = 0.02,
    min_duration_s: float = 2.0,
) -> SteadyState:
    """Longest suffix of the series whose rolling mean stays within ``tolerance``
    (absolute, in the values' units) of the suffix's own mean.

    The rolling mean over ``window_s`` (choose at least one oscillation period) smooths
    periodic wobble, so an oscillating but settled series is steady while a ramp is not.
    Walking back from the end, the suffix grows until a rolling mean whose window lies
    inside it leaves the band. The suffix's first window is then dropped (the transient
    can hide inside a window mean), and what remains must last ``min_duration_s``.
    """
    t, v = _check_series(t_ns, values)
    if not (window_s > 0 and tolerance > 0 and min_duration_s >= 0):
        raise DataError("window_s and tolerance must be positive and min_duration_s >= 0")
    nan = float("nan")
    not_found = SteadyState(False, -1, -1, -1, -1, nan, nan, 0)
    if t.size == 0:
        return not_found
    window_ns = int(round(window_s * NS_PER_S))
    rolling = _rolling_mean(t, v, window_ns)
    finite = np.isfinite(v)
    end = t.size - 1
    suffix_sum, suffix_count = 0.0, 0
    hi, lo = -math.inf, math.inf  # extremes of rolling means whose window is inside the suffix
    j = end  # rolling means at indices >= j have been folded into hi/lo
    start = end + 1
    for s in range(end, -1, -1):
        if finite[s]:
            suffix_sum += v[s]
            suffix_count += 1
        # admit rolling means whose whole window (t - window, t] now lies inside [t[s], end]
        while j >= 0 and t[j] - window_ns >= t[s]:
            if np.isfinite(rolling[j]):
                hi, lo = max(hi, rolling[j]), min(lo, rolling[j])
            j -= 1
        if suffix_count == 0:
            start = s
            continue
        mean = suffix_sum / suffix_count
        if hi > -math.inf and (hi - mean > tolerance or mean - lo > tolerance):
            break
        start = s
    # the rolling check needs at least one full window inside the suffix
    if start > end or not (hi > -math.inf) or t[end] - t[start] < window_ns:
        return not_found
    # A window mean can be in band while the transient's tail is averaged into it, so
    # the suffix's first window is dropped: the reported window holds settled samples only.
    start = int(np.searchsorted(t, t[start] + window_ns, side="left"))
    if start > end or (t[end] - t[start]) < min_duration_s * NS_PER_S:
        return not_found
    mean, cv = mean_and_cv(v[start:])
    return SteadyState(
        True,
        start,
        end,
        int(t[start]),
        int(t[end]),
        mean,
        cv,
        int(np.count_nonzero(finite[start:])),
    )


# A crossing that has not held this long is "not reached" (censored): a 10 s recording
# that reaches 90 % in its last 0.27 s has not shown that it stays there.
T90_MIN_HOLD_S = 1.0


@dataclass(frozen=True)
class StayAbove:
    """When a series settles above a level: ``t_s`` (NaN when not reached) and, when not
    reached, ``reason`` (why, in words); ``held_s``: how long the last crossing held."""

    t_s: float
    reason: str | None
    held_s: float | None = None


def stay_above(
    t_ns: np.ndarray,
    values: np.ndarray,
    level: float = 0.9,
    t0_ns: int | None = None,
    min_hold_s: float = T90_MIN_HOLD_S,
) -> StayAbove:
    """Seconds from ``t0_ns`` (default: the first sample) to the first sample after which
    every finite value stays >= ``level`` (t90 for level 0.9), provided it then holds for
    ``min_hold_s`` up to the last sample; otherwise NaN with the reason."""
    t, v = _check_series(t_ns, values)
    if not (math.isfinite(min_hold_s) and min_hold_s >= 0):
        raise DataError(f"min_hold_s must be >= 0 seconds, got {min_hold_s!r}")
    nan = float("nan")
    finite = np.isfinite(v)
    if not np.any(finite):
        return StayAbove(nan, "no usable samples")
    below = finite & (v < level)
    last_below = int(np.flatnonzero(below)[-1]) if np.any(below) else -1
    after = np.flatnonzero(finite[last_below + 1 :])
    if after.size == 0:
        return StayAbove(nan, f"never reached {level:.0%}")
    first = last_below + 1 + int(after[0])
    held_s = (int(t[-1]) - int(t[first])) / NS_PER_S
    origin = int(t[0]) if t0_ns is None else int(t0_ns)
    if held_s < min_hold_s:
        at_s = (int(t[first]) - origin) / NS_PER_S
        return StayAbove(
            nan,
            f"reached {level:.0%} at {at_s:.2f} s but the recording ended {held_s:.2f} s later "
            f"(needs a {min_hold_s:g} s hold)",
            held_s,
        )
    return StayAbove((int(t[first]) - origin) / NS_PER_S, None, held_s)


def time_to_stay_above(
    t_ns: np.ndarray,
    values: np.ndarray,
    level: float = 0.9,
    t0_ns: int | None = None,
    min_hold_s: float = T90_MIN_HOLD_S,
) -> float:
    """:func:`stay_above`'s time alone: NaN when not reached (see its reason there)."""
    return stay_above(t_ns, values, level, t0_ns, min_hold_s).t_s
