"""Feature statistics in LeRobot's layout: min, max, mean, std, count and quantiles.

Per-episode stats are exact (vectors: ``np.nanquantile`` over the episode; images: exact
histograms of the integer pixel values), written to the episodes table and merged into
``meta/stats.json`` with the count-weighted pooling LeRobot itself uses when it appends
(pooled mean and variance; quantiles averaged with count weights), so a dataset kerchief
appends to and one LeRobot appends to end with the same kind of numbers.
NaN (a signal missing at some frames) is left out of the statistics, never propagated.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

QUANTILES: tuple[float, ...] = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS: tuple[str, ...] = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)
STAT_KEYS: tuple[str, ...] = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)

Stats = dict[str, np.ndarray]


def vector_stats(values: np.ndarray) -> Stats:
    """Stats of an (N,) or (N, D) array along frames; shape (1,) or (D,) per statistic."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    n = arr.shape[0]
    dim = arr.shape[1]
    out: Stats = {"count": np.array([n], dtype=np.int64)}
    finite = np.isfinite(arr)
    if not finite.any():
        for key in STAT_KEYS:
            if key != "count":
                out[key] = np.zeros(dim)
        return out
    with np.errstate(all="ignore"):
        safe = np.where(finite, arr, np.nan)
        # A column with no finite value at all gets zeros rather than NaN stats.
        has = finite.any(axis=0)
        filled = np.where(has[None, :], safe, 0.0)
        out["min"] = np.nanmin(filled, axis=0)
        out["max"] = np.nanmax(filled, axis=0)
        out["mean"] = np.nanmean(filled, axis=0)
        out["std"] = np.nanstd(filled, axis=0)
        q = np.nanquantile(filled, QUANTILES, axis=0)
    for i, key in enumerate(QUANTILE_KEYS):
        out[key] = q[i]
    return out


class HistogramStats:
    """Running per-channel stats of integer images (uint8 color or uint16 depth).

    Exact: a full histogram per channel over the value range, so quantiles need no
    sampling. ``scale`` divides every statistic except count (255 for RGB, as LeRobot
    stores RGB stats in [0, 1]; 1 for depth in its stored unit).
    """

    def __init__(self, channels: int, levels: int, scale: float = 1.0) -> None:
        self.channels = channels
        self.levels = levels
        self.scale = float(scale)
        self.hist = np.zeros((channels, levels), dtype=np.int64)
        self.frames = 0

    def update(self, image: np.ndarray) -> None:
        """Add one (H, W, C) or (H, W) image."""
        img = image.reshape(image.shape[0], image.shape[1], -1)
        for c in range(self.channels):
            self.hist[c] += np.bincount(img[..., c].ravel(), minlength=self.levels)[: self.levels]
        self.frames += 1

    def stats(self) -> Stats:
        values = np.arange(self.levels, dtype=np.float64)
        out: Stats = {"count": np.array([self.frames], dtype=np.int64)}
        per: dict[str, list[float]] = {k: [] for k in STAT_KEYS if k != "count"}
        for c in range(self.channels):
            h = self.hist[c]
            total = h.sum()
            if total == 0:
                for k in per:
                    per[k].append(0.0)
                continue
            nz = np.nonzero(h)[0]
            mean = float((h * values).sum() / total)
            var = float((h * (values - mean) ** 2).sum() / total)
            per["min"].append(float(nz[0]))
            per["max"].append(float(nz[-1]))
            per["mean"].append(mean)
            per["std"].append(var**0.5)
            cdf = np.cumsum(h) / total
            for q, key in zip(QUANTILES, QUANTILE_KEYS, strict=True):
                per[key].append(float(np.searchsorted(cdf, q)))
        for k, v in per.items():
            out[k] = np.asarray(v).reshape(self.channels, 1, 1) / self.scale
        return out


def aggregate(stats_list: Iterable[Stats]) -> Stats:
    """Pool several episodes' stats of one feature (count-weighted mean and variance)."""
    items = [s for s in stats_list if int(np.asarray(s["count"]).sum()) > 0]
    if not items:
        raise ValueError("no statistics to aggregate")
    counts = np.array([float(np.asarray(s["count"]).sum()) for s in items])
    total = counts.sum()
    means = np.stack([np.asarray(s["mean"], dtype=np.float64) for s in items])
    variances = np.stack([np.asarray(s["std"], dtype=np.float64) ** 2 for s in items])
    w = counts.reshape((-1,) + (1,) * (means.ndim - 1))
    mean = (means * w).sum(axis=0) / total
    var = ((variances + (means - mean) ** 2) * w).sum(axis=0) / total
    out: Stats = {
        "min": np.min(np.stack([np.asarray(s["min"], dtype=np.float64) for s in items]), axis=0),
        "max": np.max(np.stack([np.asarray(s["max"], dtype=np.float64) for s in items]), axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(total)], dtype=np.int64),
    }
    for key in QUANTILE_KEYS:
        if all(key in s for s in items):
            qs = np.stack([np.asarray(s[key], dtype=np.float64) for s in items])
            out[key] = (qs * w).sum(axis=0) / total
    return out


def to_json(stats: Stats) -> dict[str, list]:
    """Plain lists for stats.json (count as integers)."""
    return {
        k: (np.asarray(v).astype(np.int64).tolist() if k == "count" else np.asarray(v).tolist())
        for k, v in stats.items()
    }


def from_json(obj: dict[str, list]) -> Stats:
    return {
        k: np.asarray(v, dtype=np.int64 if k == "count" else np.float64) for k, v in obj.items()
    }
