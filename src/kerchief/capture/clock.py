"""Clock sync: put camera frames on the host clock.

The camera stamps frames with its own clock (``device_t_ns``); the host stamps their
arrival (``host_t_ns``). Arrival = exposure + a minimum transfer latency + a delay that
is never negative (USB and scheduling only ever add time), so the fitted line is the
*lower envelope* of (device, host) points: the line below every point that minimises
the total gap (the linear-programming skew estimator of Moon, Skelly & Towsley, 1999).
It is exact for any one-sided jitter given enough points, where least squares would be
pulled up by the mean delay and made noisy by its spread. Gross outliers (frames that
arrived far too late, or timestamps from a glitch) are removed first with a
Theil-Sen-style median fit and a MAD threshold.

``offset`` is host minus device time at the first frame; ``drift_ppm`` how many ns per
ms the camera clock runs slow ((host rate / device rate - 1) * 1e6).
"""

from __future__ import annotations

import bisect
from dataclasses import asdict, dataclass

import numpy as np

from kerchief.errors import DataError

MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ClockFit:
    """host_ns = ref_host_ns + (device_ns - ref_device_ns) * (1 + drift_ppm * 1e-6)."""

    ref_device_ns: int
    ref_host_ns: int
    drift_ppm: float
    residual_ms: float  # RMS of inlier arrival delays above the fitted line
    residual_max_ms: float
    n_frames: int
    n_outliers: int
    method: str

    @property
    def offset_ns(self) -> int:
        return self.ref_host_ns - self.ref_device_ns

    @property
    def offset_ms(self) -> float:
        return self.offset_ns / 1e6

    def to_host_ns(self, device_ns: np.ndarray | int) -> np.ndarray:
        d = np.asarray(device_ns, dtype=np.int64) - self.ref_device_ns
        # integer part exact, drift correction in float (tiny, so float is plenty)
        return self.ref_host_ns + d + np.round(d * (self.drift_ppm * 1e-6)).astype(np.int64)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["offset_ns"] = self.offset_ns
        out["offset_ms"] = self.offset_ms
        return out


def _median_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Median of slopes between points half the series apart (robust, O(n))."""
    half = len(x) // 2
    dx = x[half : 2 * half] - x[:half]
    ok = dx > 0
    if not ok.any():
        return 0.0
    return float(np.median((y[half : 2 * half] - y[:half])[ok] / dx[ok]))


def _lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return np.array(hull)


def _lower_envelope(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Line under every point minimising the summed gap: the hull edge spanning mean(x)."""
    hull = _lower_hull(x, y)
    if len(hull) == 1:
        return 0.0, float(y[hull[0]])
    xm = float(x.mean())
    k = int(np.searchsorted(x[hull], xm))
    k = min(max(k, 1), len(hull) - 1)
    a, b = hull[k - 1], hull[k]
    slope = (y[b] - y[a]) / (x[b] - x[a])
    return float(slope), float(y[a] - slope * x[a])


def fit_clock(
    device_ns: np.ndarray,
    host_ns: np.ndarray,
    method: str = "envelope",
    outlier_mad: float = 6.0,
    min_outlier_ms: float = 1.0,
) -> ClockFit:
    """Fit host time as a linear function of device time (offset + drift), robustly.

    ``method`` is ``"envelope"`` (default, for one-sided arrival delays) or ``"trimmed"``
    (least squares on the inliers, for symmetric noise).
    """
    device_ns = np.asarray(device_ns, dtype=np.int64)
    host_ns = np.asarray(host_ns, dtype=np.int64)
    if device_ns.shape != host_ns.shape or device_ns.ndim != 1:
        raise DataError("device and host timestamps must be 1-D arrays of equal length")
    if len(device_ns) < 2:
        raise DataError(f"clock fit needs at least 2 frames, got {len(device_ns)}")
    if method not in ("envelope", "trimmed"):
        raise DataError(f"unknown clock fit method {method!r} (envelope or trimmed)")
    order = np.argsort(device_ns, kind="stable")
    d, h = device_ns[order], host_ns[order]
    # Work relative to the first frame: x = device time since then, y = how much the
    # host-minus-device difference has changed. Both small, so float64 is exact enough.
    x = (d - d[0]).astype(np.float64)
    y = ((h - d) - (h[0] - d[0])).astype(np.float64)
    slope = _median_slope(x, y)
    r = y - slope * x
    r -= np.median(r)
    mad = float(np.median(np.abs(r))) * MAD_TO_SIGMA
    keep = np.abs(r) <= max(outlier_mad * mad, min_outlier_ms * 1e6)
    if keep.sum() < 2:
        keep[:] = True
    xk, yk = x[keep], y[keep]
    if method == "envelope":
        slope, icpt = _lower_envelope(xk, yk)
    else:
        slope, icpt = np.polyfit(xk, yk, 1) if np.ptp(xk) > 0 else (0.0, float(yk.mean()))
    resid = yk - (icpt + slope * xk)
    ref_host = int(h[0] - d[0]) + int(round(icpt)) + int(d[0])
    return ClockFit(
        ref_device_ns=int(d[0]),
        ref_host_ns=ref_host,
        drift_ppm=float(slope) * 1e6,
        residual_ms=float(np.sqrt(np.mean(resid**2))) / 1e6,
        residual_max_ms=float(np.max(np.abs(resid))) / 1e6,
        n_frames=len(d),
        n_outliers=int((~keep).sum()),
        method=method,
    )


@dataclass(frozen=True)
class FrameTiming:
    period_ns: int
    dropped_frames: int
    duplicated_frames: int
    gaps: list[tuple[int, int]]  # (position after which frames are missing, how many)

    def to_dict(self) -> dict:
        return asdict(self)


def frame_timing(device_ns: np.ndarray, fps: float | None = None) -> FrameTiming:
    """Dropped frames (device-time gaps of k periods -> k-1 drops) and duplicates."""
    d = np.asarray(device_ns, dtype=np.int64)
    if len(d) < 2:
        return FrameTiming(0 if fps is None else int(1e9 / fps), 0, 0, [])
    diffs = np.diff(d)
    period = int(round(1e9 / fps)) if fps else int(np.median(diffs[diffs > 0]))
    duplicated = int((diffs < period // 2).sum())
    steps = np.rint(diffs / period).astype(np.int64)
    gaps = [(int(i), int(s - 1)) for i, s in enumerate(steps) if s >= 2]
    return FrameTiming(period, sum(g[1] for g in gaps), duplicated, gaps)


class RunningClock:
    """The lower envelope fitted causally: each frame's host time from the frames seen so far.

    Live cannot wait for a whole session's frames, so live and process both put a frame on
    the host clock with :func:`fit_clock`'s envelope rule applied to that frame and the ones
    before it (the lower hull of (device, host - device) kept incrementally, the edge spanning
    the mean device time, evaluated at the frame). Fed the same frames in the same order it
    gives the same integers in both. A frame without a device time, or whose device time does
    not increase, keeps its arrival time (counted in ``arrival_frames``).
    """

    def __init__(self) -> None:
        self._ref: tuple[int, int] | None = None  # (device, host - device) of the first frame
        self._hull: list[tuple[int, int]] = []
        self._sum_x = 0
        self._n = 0
        self._last_device: int | None = None
        self.arrival_frames = 0

    def host_ns(self, device_ns: int | None, host_ns: int) -> int:
        if (
            device_ns is None
            or device_ns < 0
            or (self._last_device is not None and device_ns <= self._last_device)
        ):
            self.arrival_frames += 1
            return int(host_ns)
        self._last_device = int(device_ns)
        if self._ref is None:
            self._ref = (int(device_ns), int(host_ns) - int(device_ns))
        x = int(device_ns) - self._ref[0]
        y = int(host_ns) - int(device_ns) - self._ref[1]
        self._add(x, y)
        return int(device_ns) + self._ref[1] + int(round(self._line_at(x)))

    def _add(self, x: int, y: int) -> None:
        hull = self._hull
        while len(hull) >= 2:  # Andrew's monotone chain, one point at a time (exact ints)
            (xa, ya), (xb, yb) = hull[-2], hull[-1]
            if (xb - xa) * (y - ya) - (yb - ya) * (x - xa) <= 0:
                hull.pop()
            else:
                break
        hull.append((x, y))
        self._sum_x += x
        self._n += 1

    def _line_at(self, x: int) -> float:
        hull = self._hull
        if len(hull) == 1:
            return float(hull[0][1])
        mean_x = self._sum_x / self._n
        k = bisect.bisect_left([p[0] for p in hull], mean_x)
        k = min(max(k, 1), len(hull) - 1)
        (xa, ya), (xb, yb) = hull[k - 1], hull[k]
        slope = (yb - ya) / (xb - xa)
        return ya + slope * (x - xa)
