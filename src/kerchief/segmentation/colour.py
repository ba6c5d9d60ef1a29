"""Colour classification of cloth against background: two Gaussians in RGB turned into a
32^3 look-up table (one table look-up per pixel).

The table is indexed with NumPy, not ``cv2.calcBackProject``: OpenCV 5.1's back-projection
of a 3-D histogram bins the third channel as 0 whatever its value (it classified on red
and green alone); tests/test_segmentation_classical.py pins the look-up against NumPy.
"""

from __future__ import annotations

import cv2
import numpy as np

from kerchief.segmentation.track_kernel import mahalanobis

_BINS = 32  # per channel: 32^3 colour cells, each 8 levels wide
_MAX_SAMPLES = 20_000  # pixels per class and frame used to fit a colour model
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

    def add(self, rgb: np.ndarray) -> None:
        x = rgb.reshape(-1, 3).astype(np.float64)
        self.n += x.shape[0]
        self.s += x.sum(axis=0)
        self.ss += x.T @ x

    def mean_cov(self, shading_spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance; ``shading_spread`` widens the covariance along the mean
        colour's direction by that fraction of its length (1 sigma): folds and lighting
        scale a cloth's colour, they do not change its hue. The 16 (4 levels squared)
        floor covers LUT quantisation and a perfectly flat colour."""
        mean = self.s / self.n
        cov = self.ss / self.n - np.outer(mean, mean) + np.eye(3) * 16.0
        return mean, cov + shading_spread**2 * np.outer(mean, mean)


def _log_density(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    maha = mahalanobis(x, np.asarray(mean, np.float64), np.linalg.inv(cov))
    return -0.5 * (maha + np.log(np.linalg.det(cov)))


_GRID = (
    np.stack(np.meshgrid(*[np.arange(_BINS)] * 3, indexing="ij"), axis=-1).reshape(-1, 3) + 0.5
) * (256 / _BINS)


def _samples(color: np.ndarray, where: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``color[where]``, at most _MAX_SAMPLES of its rows drawn without replacement: the
    same rows in the same order, but only the drawn pixels are gathered (a frame's
    background is ~10x more pixels than are kept)."""
    at = np.flatnonzero(where)
    if at.size > _MAX_SAMPLES:
        at = at[rng.choice(at.size, _MAX_SAMPLES, replace=False)]
    return color.reshape(-1, 3)[at]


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
    ) -> None:
        """Add the pixels of ``cloth``/``background`` to the statistics (after scaling the
        old ones by ``keep``: < 1 forgets slowly) and rebuild the LUT."""
        rng = np.random.default_rng(seed)
        if np.count_nonzero(cloth) < 16 or np.count_nonzero(background) < 16:
            return
        self.cloth.decay(keep)
        self.background.decay(keep)
        self.cloth.add(_samples(color, cloth, rng))
        self.background.add(_samples(color, background, rng))
        mean_f, cov_f = self.cloth.mean_cov(self.shading_spread)
        mean_b, cov_b = self.background.mean_cov()
        # One covariance for both classes (the average, not count-weighted): the boundary
        # then lies halfway between them. With its own, much tighter covariance the plain
        # dark background would lose every odd pixel near the cloth's edge (JPEG ringing,
        # chroma bleeding) to the broader cloth model.
        pooled = 0.5 * (cov_f + cov_b)
        llr = _log_density(_GRID, mean_f, pooled) - _log_density(_GRID, mean_b, pooled)
        self.lut = llr > _LLR_THRESHOLD  # flat, cell (r >> 3) * 1024 + (g >> 3) * 32 + (b >> 3)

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
    ) -> None:
        if keep >= 1.0:
            return
        rng = np.random.default_rng(seed)
        fg = fit_mixture(_samples(color, cloth, rng)[:5000], self.components, seed)
        bg = fit_mixture(_samples(color, background, rng)[:5000], self.components, seed + 1)
        if fg is None or bg is None:
            return
        self.log_cloth = keep * self.log_cloth + (1 - keep) * mixture_log_density(
            _GRID, fg, self.floor
        )
        self.log_background = keep * self.log_background + (1 - keep) * mixture_log_density(
            _GRID, bg, self.floor
        )
        self.lut = self.log_cloth - self.log_background > _LLR_THRESHOLD

    def add_background(self, color: np.ndarray, background: np.ndarray, seed: int) -> None:
        """Widen the background class with a mixture fitted to ``background`` pixels: GrabCut
        saw only the box's surroundings, the tracker classifies a wider window, so the
        background is the union of both (the larger of the two densities)."""
        rng = np.random.default_rng(seed)
        bg = fit_mixture(_samples(color, background, rng)[:5000], self.components, seed)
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
