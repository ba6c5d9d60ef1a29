"""Colour classification of cloth against background: two Gaussians in RGB turned into a
32^3 look-up table (one table look-up per pixel).

The table is indexed with NumPy, not ``cv2.calcBackProject``: OpenCV 5.1's back-projection
of a 3-D histogram bins the third channel as 0 whatever its value (it classified on red
and green alone); tests/test_segmentation_classical.py pins the look-up against NumPy.
"""

from __future__ import annotations

import numpy as np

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
    inv = np.linalg.inv(cov)
    d = x - mean
    maha = np.einsum("ij,jk,ik->i", d, inv, d)
    return -0.5 * (maha + np.log(np.linalg.det(cov)))


_GRID = (
    np.stack(np.meshgrid(*[np.arange(_BINS)] * 3, indexing="ij"), axis=-1).reshape(-1, 3) + 0.5
) * (256 / _BINS)


def _subsample(pixels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    if pixels.shape[0] > _MAX_SAMPLES:
        pixels = pixels[rng.choice(pixels.shape[0], _MAX_SAMPLES, replace=False)]
    return pixels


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
        fg, bg = color[cloth], color[background]
        if fg.shape[0] < 16 or bg.shape[0] < 16:
            return
        self.cloth.decay(keep)
        self.background.decay(keep)
        self.cloth.add(_subsample(fg, rng))
        self.background.add(_subsample(bg, rng))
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
