"""Colour classification of cloth against background: two Gaussians in RGB turned into a
32^3 look-up table (one table look-up per pixel).

The table is indexed with NumPy, not ``cv2.calcBackProject``: OpenCV 5.1's back-projection
of a 3-D histogram bins the third channel as 0 whatever its value (it classified on red
and green alone); tests/test_segmentation_classical.py pins the look-up against NumPy.
"""

from __future__ import annotations

import cv2
import numpy as np

from kerchief.segmentation import track_kernel as tk
from kerchief.segmentation.track_kernel import mahalanobis

_BINS = 32  # per channel: 32^3 colour cells, each 8 levels wide
_MAX_SAMPLES = 20_000  # pixels per class and frame a colour model's Gaussian counts
_FIT_SAMPLES = 5_000  # pixels per class a mixture is fitted to by k-means
_LLR_THRESHOLD = 0.0  # log-likelihood ratio above which a colour is cloth (equal priors)


class _Gaussian:
    """Running mean/covariance of RGB samples (sufficient statistics)."""

    def __init__(self) -> None:
        self.n = 0
        self.s = np.zeros(3)
        self.ss = np.zeros((3, 3))

    def decay(self, keep: float) -> None:
        self.n *= keep
        self.s *= keep
        self.ss *= keep

    def add(self, sums: np.ndarray) -> None:
        """Add a class's integer sums (count, r g b, rr rg rb gg gb bb; :func:`class_sums`)
        as at most _MAX_SAMPLES pixels: the sums scaled to that count are what a draw of
        _MAX_SAMPLES of its pixels gives on average, without the draw's noise."""
        n = int(sums[0])
        if n == 0:
            return
        scale = min(1.0, _MAX_SAMPLES / n)
        self.n += min(n, _MAX_SAMPLES)
        self.s += sums[1:4] * scale
        self.ss += sums[_UPPER] * scale

    def mean_cov(self, shading_spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance; ``shading_spread`` widens the covariance along the mean
        colour's direction by that fraction of its length (1 sigma): folds and lighting
        scale a cloth's colour, they do not change its hue. The 16 (4 levels squared)
        floor covers LUT quantisation and a perfectly flat colour."""
        mean = self.s / self.n
        cov = self.ss / self.n - np.outer(mean, mean) + np.eye(3) * 16.0
        return mean, cov + shading_spread**2 * np.outer(mean, mean)


_CENTRES = (np.arange(_BINS) + 0.5) * (256 / _BINS)  # a cell's colour along each channel
_GRID = np.stack(np.meshgrid(*[_CENTRES] * 3, indexing="ij"), axis=-1).reshape(-1, 3)


def _linear_table(mean_f: np.ndarray, mean_b: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The 32^3 table of log N(x; mean_f, cov) - log N(x; mean_b, cov) > threshold at the
    cells' colours x: with one covariance the quadratic terms cancel, leaving x . v - o,
    v = C^-1 (mean_f - mean_b), o = (mean_f^T C^-1 mean_f - mean_b^T C^-1 mean_b) / 2,
    a sum of one term per channel (three 32-vectors added across the grid). Flat, cell
    (r >> 3) * 1024 + (g >> 3) * 32 + (b >> 3)."""
    inv = np.linalg.inv(cov)
    v = inv @ (mean_f - mean_b)
    offset = 0.5 * (mean_f @ inv @ mean_f - mean_b @ inv @ mean_b)
    r, g, b = (_CENTRES * v[i] for i in range(3))
    out = np.empty(_BINS**3, np.bool_)
    # (r + g) + (b - offset) > threshold per cell: NumPy's broadcast sum, compiled
    tk.linear_table(r, g, b - offset, _LLR_THRESHOLD, out)
    return out


# the (3, 3) second moments of a class from its six sums rr rg rb gg gb bb
_UPPER = np.array([[4, 5, 6], [5, 7, 8], [6, 8, 9]])


def class_sums(
    color: np.ndarray, cloth: np.ndarray, background: np.ndarray, backend: str = "numba"
) -> np.ndarray:
    """(2, 10) int64: the count, the sums of r, g, b and of rr, rg, rb, gg, gb, bb of the
    ``cloth`` pixels (row 0) and of the ``background`` pixels (row 1; disjoint bool masks).
    Integers, so both backends give the same numbers (``"numpy"``, the reference)."""
    out = np.zeros((2, 10), np.int64)
    if backend == "numba":
        step = tk.CLASS_SUMS_MAX_WIDTH
        for c0 in range(0, color.shape[1], step):  # one piece for any camera's frame
            piece = np.s_[:, c0 : c0 + step]
            planes = cv2.split(np.ascontiguousarray(color[piece]))
            for row, where in zip(out, (cloth, background), strict=True):
                tk.class_sums(*planes, np.ascontiguousarray(where[piece]).view(np.uint8), row)
        return out
    for row, where in zip(out, (cloth, background), strict=True):
        x = color[where].astype(np.int64)
        row[0], row[1:4] = x.shape[0], x.sum(axis=0)
        row[4:] = (x.T @ x)[np.triu_indices(3)]
    return out


def class_sample(
    color: np.ndarray, where: np.ndarray, n: int, rng: np.random.Generator, backend: str = "numba"
) -> np.ndarray:
    """(m, 3) colours of m = min(n, pixels) of ``where``'s pixels spread evenly over them
    in raster order from a random start (a systematic sample: every k-th pixel, k =
    pixels / n, as representative as a random draw and one pass to gather)."""
    count = int(np.count_nonzero(where))
    if count <= n:
        return color[where]
    ranks = (np.arange(n, dtype=np.int64) * count) // n + int(rng.integers(count // n))
    if backend == "numba":
        out = np.empty((n, 3), np.uint8)
        tk.gather_ranks(color, where, ranks, out)
        return out
    return color[where][ranks]


class ColourModel:
    """Cloth-vs-background colour classifier as a 32^3 look-up table."""

    def __init__(self, shading_spread: float = 0.15) -> None:
        self.shading_spread = shading_spread
        self.cloth = _Gaussian()
        self.background = _Gaussian()
        self.lut: np.ndarray | None = None

    def learn(
        self,
        color: np.ndarray,
        cloth: np.ndarray,
        background: np.ndarray,
        seed: int,
        keep: float = 1.0,
        backend: str = "numba",
    ) -> None:
        """Add the pixels of ``cloth``/``background`` to the statistics (after scaling the
        old ones by ``keep``: < 1 forgets slowly) and rebuild the LUT; ``seed`` is unused
        (the statistics are sums, not a draw)."""
        self.learn_sums(class_sums(color, cloth, background, backend), keep)

    def learn_sums(self, sums: np.ndarray, keep: float = 1.0) -> None:
        """:meth:`learn` from the classes' :func:`class_sums` (cloth, background)."""
        if sums[0, 0] < 16 or sums[1, 0] < 16:
            return
        self.cloth.decay(keep)
        self.background.decay(keep)
        self.cloth.add(sums[0])
        self.background.add(sums[1])
        mean_f, cov_f = self.cloth.mean_cov(self.shading_spread)
        mean_b, cov_b = self.background.mean_cov()
        # One covariance for both classes (the average, not count-weighted): the boundary
        # then lies halfway between them. With its own, much tighter covariance the plain
        # dark background would lose every odd pixel near the cloth's edge (JPEG ringing,
        # chroma bleeding) to the broader cloth model.
        pooled = 0.5 * (cov_f + cov_b)
        self.lut = _linear_table(mean_f, mean_b, pooled)

    def snapshot(self) -> ColourModel:
        """An independent copy (the table is shared: ``learn`` replaces it, never edits it)."""
        out = ColourModel(self.shading_spread)
        for name in ("cloth", "background"):
            g, c = getattr(self, name), getattr(out, name)
            c.n, c.s, c.ss = g.n, g.s.copy(), g.ss.copy()
        out.lut = self.lut
        return out

    def classify(self, color: np.ndarray) -> np.ndarray:
        """Cloth pixels (bool) of an (H, W, 3) uint8 image."""
        assert self.lut is not None
        return self.lut[lut_index(color)]


def lut_index(color: np.ndarray) -> np.ndarray:
    """Table cell of every pixel of an (H, W, 3) uint8 image (uint16, 32 levels a channel)."""
    q = np.right_shift(color, 3)
    idx = q[..., 0].astype(np.uint16)
    idx <<= 5
    idx |= q[..., 1]
    idx <<= 5
    idx |= q[..., 2]
    return idx


def mixture_log_density(x: np.ndarray, model: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Log density of rows of ``x`` (N, 3) under a Gaussian mixture in OpenCV GrabCut's
    layout (K weights, K means, K covariances; 13 K doubles); ``floor`` is added to each
    covariance's diagonal."""
    m = np.asarray(model, np.float64).ravel()
    k = m.size // 13
    weights, means = m[:k], m[k : 4 * k].reshape(k, 3)
    covs = m[4 * k :].reshape(k, 3, 3) + np.eye(3) * max(floor, 1e-2)
    out = np.full(x.shape[0], -np.inf)
    for j in range(k):
        if weights[j] <= 0:
            continue
        maha = mahalanobis(x, means[j], np.linalg.inv(covs[j]))
        out = np.logaddexp(out, np.log(weights[j]) - 0.5 * (maha + np.log(np.linalg.det(covs[j]))))
    return out


def fit_mixture(pixels: np.ndarray, k: int, seed: int) -> np.ndarray | None:
    """A k-component Gaussian mixture (GrabCut layout) of RGB samples by k-means."""
    x = pixels.reshape(-1, 3).astype(np.float32)
    if x.shape[0] < 4 * k:
        return None
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 1.0)
    _, labels, _ = cv2.kmeans(x, k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    weights, means, covs = np.zeros(k), np.zeros((k, 3)), np.tile(np.eye(3), (k, 1, 1))
    for j in range(k):
        xj = x[labels == j].astype(np.float64)
        if xj.shape[0] < 2:
            continue
        weights[j] = xj.shape[0] / x.shape[0]
        means[j] = xj.mean(axis=0)
        covs[j] = np.cov(xj, rowvar=False) + np.eye(3) * 1e-2
    return np.concatenate([weights, means.ravel(), covs.ravel()])[None, :]


class MixtureColourModel:
    """Cloth-vs-background classifier from two Gaussian mixtures (one per class), as the
    same 32^3 table: for many-coloured cloth (checks, prints) and backgrounds.

    It starts from the mixtures GrabCut fitted at initialisation. ``learn`` with
    ``keep`` < 1 refits both mixtures by k-means on the given pixels and blends their
    log-density tables into the old ones with weight ``keep`` (slow lighting changes);
    ``keep`` = 1 (the first frames) leaves the initial mixtures as they are.
    """

    components = 5

    def __init__(self, cloth: np.ndarray, background: np.ndarray, floor: float = 25.0) -> None:
        # the floor (5 levels, squared) covers pixel noise at full resolution: GrabCut
        # fitted the mixtures on a down-scaled, so smoother, frame
        self.floor = floor
        self.log_cloth = mixture_log_density(_GRID, cloth, floor)
        self.log_background = mixture_log_density(_GRID, background, floor)
        self.lut: np.ndarray | None = self.log_cloth - self.log_background > _LLR_THRESHOLD

    def learn(
        self,
        color: np.ndarray,
        cloth: np.ndarray,
        background: np.ndarray,
        seed: int,
        keep: float = 1.0,
        backend: str = "numba",
    ) -> None:
        if keep >= 1.0:
            return
        rng = np.random.default_rng(seed)
        fg = fit_mixture(
            class_sample(color, cloth, _FIT_SAMPLES, rng, backend), self.components, seed
        )
        bg = fit_mixture(
            class_sample(color, background, _FIT_SAMPLES, rng, backend), self.components, seed + 1
        )
        if fg is None or bg is None:
            return
        self.log_cloth = keep * self.log_cloth + (1 - keep) * mixture_log_density(
            _GRID, fg, self.floor
        )
        self.log_background = keep * self.log_background + (1 - keep) * mixture_log_density(
            _GRID, bg, self.floor
        )
        self.lut = self.log_cloth - self.log_background > _LLR_THRESHOLD

    def add_background(
        self, color: np.ndarray, background: np.ndarray, seed: int, backend: str = "numba"
    ) -> None:
        """Widen the background class with a mixture fitted to ``background`` pixels: GrabCut
        saw only the box's surroundings, the tracker classifies a wider window, so the
        background is the union of both (the larger of the two densities)."""
        rng = np.random.default_rng(seed)
        bg = fit_mixture(class_sample(color, background, _FIT_SAMPLES, rng, backend),
                         self.components, seed)  # fmt: skip
        if bg is None:
            return
        self.log_background = np.maximum(
            self.log_background, mixture_log_density(_GRID, bg, self.floor)
        )
        self.lut = self.log_cloth - self.log_background > _LLR_THRESHOLD

    def snapshot(self) -> MixtureColourModel:
        out = object.__new__(MixtureColourModel)
        out.floor, out.log_cloth, out.log_background, out.lut = (
            self.floor, self.log_cloth, self.log_background, self.lut,
        )  # fmt: skip
        return out

    def classify(self, color: np.ndarray) -> np.ndarray:
        """Cloth pixels (bool) of an (H, W, 3) uint8 image."""
        assert self.lut is not None
        return self.lut[lut_index(color)]
