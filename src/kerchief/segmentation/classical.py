"""Classical cloth segmenter (default, no weights): colour model + depth band + morphology.

Per frame: a colour look-up table (a quadratic discriminant between a Gaussian model of
the cloth's colour and one of the background, learnt from the prompt or from the first
frames) marks cloth-coloured pixels; a depth band around the cloth's last median depth
removes things in front of or behind it (pixels without depth are kept, so holes in the
depth never cut the mask); an opening and a closing clean speckle; and the connected
region that continues the previous frame's mask (or holds the prompt) is kept.

Without a prompt the first frame is bootstrapped from its border: the border is taken as
background, and the largest region whose colour the border model does not explain is
the cloth (the camera looks at the cloth, which fills the middle of the picture).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from kerchief.errors import ConfigError
from kerchief.segmentation.base import Prompt, Segmenter, check_frame
from kerchief.types import Frame

_BINS = 32  # per channel: 32^3 colour cells, each 8 levels wide
_MAX_SAMPLES = 20_000  # pixels per class and frame used to fit a colour model
_LLR_THRESHOLD = 0.0  # log-likelihood ratio above which a colour is cloth (equal priors)


@dataclass(frozen=True)
class ClassicalConfig:
    """Tuning of :class:`ClassicalSegmenter` (defaults suit a coloured cloth on a plain
    background seen from 0.3-3 m)."""

    learn_frames: int = 5  # colour statistics accumulate over this many first frames
    adapt_every: int = 10  # then follow slow lighting changes every N frames (0: never)
    adapt_keep: float = 0.7  # weight left to the old statistics at each adaptation
    depth_band_m: float = 0.3  # half width of the depth band around the cloth's median depth
    depth_scale: float = 0.001  # metres per unit of integer depth
    morph_px: int = 5  # opening/closing kernel diameter
    border_frac: float = 0.06  # auto prompt: border width as a fraction of the frame size
    bootstrap_chi2: float = 30.0  # auto prompt: Mahalanobis^2 beyond which a pixel is "not border"
    min_region_px: int = 64  # smaller regions are never the cloth
    # classify only a window around the last mask (its reach, as region keeping uses);
    # a mask touching the window's edge is redone on the whole frame
    roi: bool = True

    def __post_init__(self) -> None:
        if self.learn_frames < 1:
            raise ConfigError(f"learn_frames must be >= 1, got {self.learn_frames}")
        if not self.depth_band_m > 0 or not self.depth_scale > 0:
            raise ConfigError("depth_band_m and depth_scale must be positive")
        if self.adapt_every < 0 or not 0 < self.adapt_keep <= 1:
            raise ConfigError("adapt_every must be >= 0 and adapt_keep in (0, 1]")
        if self.morph_px < 1:
            raise ConfigError(f"morph_px must be >= 1, got {self.morph_px}")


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
    """Cloth-vs-background colour classifier as a 32^3 LUT applied with calcBackProject."""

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
        self.lut = (
            np.where(llr > _LLR_THRESHOLD, 255.0, 0.0)
            .astype(np.float32)
            .reshape(_BINS, _BINS, _BINS)
        )

    def classify(self, color: np.ndarray) -> np.ndarray:
        assert self.lut is not None
        scores = cv2.calcBackProject([color], [0, 1, 2], self.lut, [0, 256, 0, 256, 0, 256], 1)
        return scores > 0


def _border_mask(h: int, w: int, frac: float) -> np.ndarray:
    b = max(1, int(round(min(h, w) * frac)))
    m = np.zeros((h, w), bool)
    m[:b], m[-b:], m[:, :b], m[:, -b:] = True, True, True, True
    return m


def _outliers_of(color: np.ndarray, sample: np.ndarray, chi2: float) -> np.ndarray:
    """Pixels whose RGB is far (Mahalanobis) from the Gaussian of ``sample`` pixels.

    Plain RGB here, not chromaticity: on a dark background chromaticity is mostly noise,
    while the cloth stands out in every channel."""
    x = sample.reshape(-1, 3).astype(np.float64)
    mean = x.mean(axis=0)
    cov = np.cov(x, rowvar=False) + np.eye(3) * 16.0
    d = color.reshape(-1, 3).astype(np.float32) - mean.astype(np.float32)
    maha = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov).astype(np.float32), d)
    return (maha > chi2).reshape(color.shape[:2])


class ClassicalTracker:
    """Frame-by-frame state of the classical segmenter (also used by SAM-2 for prompts)."""

    def __init__(self, config: ClassicalConfig | None = None, seed: int = 0) -> None:
        self.config = config or ClassicalConfig()
        self.seed = seed
        self.colour = ColourModel()
        self.prev: np.ndarray | None = None
        self.depth_ref: float | None = None  # in the frame's depth units
        self.frames_learnt = 0
        self.frames_seen = 0
        k = self.config.morph_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        self._seed_points: list[tuple[int, int]] = []
        self._prev_centroid: tuple[float, float] = (0.0, 0.0)
        self._prev_reach: float | None = None
        self._next_shape: tuple[float, float, float] | None = None

    # -- bootstrap ----------------------------------------------------------------------
    def _initial_mask(self, frame: Frame, prompt: Prompt | None) -> np.ndarray:
        color = frame.color
        h, w = color.shape[:2]
        cfg = self.config
        if prompt is not None and prompt.box_xyxy is not None:
            x0, y0, x1, y1 = (int(round(v)) for v in prompt.box_xyxy)
            inside = np.zeros((h, w), bool)
            inside[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
            candidates = inside & _outliers_of(color, color[~inside], cfg.bootstrap_chi2)
        elif prompt is not None and prompt.positive_points:
            # colour of small patches around the cloth points versus the frame border
            cloth = np.zeros((h, w), bool)
            for x, y in prompt.positive_points:
                cloth[max(0, y - 3) : y + 4, max(0, x - 3) : x + 4] = True
            border = _border_mask(h, w, cfg.border_frac) & ~cloth
            for (x, y), label in zip(prompt.points_xy, prompt.point_labels, strict=True):
                if not label:
                    border[max(0, int(y) - 3) : int(y) + 4, max(0, int(x) - 3) : int(x) + 4] = True
            model = ColourModel()
            model.learn(color, cloth, border, self.seed)
            candidates = model.classify(color) if model.lut is not None else cloth
        else:
            border = _border_mask(h, w, cfg.border_frac)
            candidates = _outliers_of(color, color[border], cfg.bootstrap_chi2) & ~border
        candidates = self._clean(candidates)
        self._seed_points = prompt.positive_points if prompt is not None else []
        return self._pick_region(candidates, None)

    # -- per frame ----------------------------------------------------------------------
    def _clean(self, mask: np.ndarray) -> np.ndarray:
        m = mask.astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel)
        return m

    def _pick_region(
        self, mask_u8: np.ndarray, prev: np.ndarray | None, offset: tuple[int, int] = (0, 0)
    ) -> np.ndarray:
        """Keep the regions of the cloth: those overlapping ``prev`` or lying within its
        reach (a spinning cloth turns tens of degrees per frame, so a thin fold may not
        overlap its last position, but it stays around the spin axis); without ``prev``
        the region holding a seed point, else the largest one."""
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask_u8, connectivity=8)
        if n <= 1:
            return np.zeros(mask_u8.shape, bool)
        if offset != (0, 0):  # a window of the frame: statistics in frame coordinates
            centroids = centroids + np.array(offset, dtype=np.float64)
            stats = stats.copy()
            stats[:, cv2.CC_STAT_LEFT] += offset[0]
            stats[:, cv2.CC_STAT_TOP] += offset[1]
        areas = stats[1:, cv2.CC_STAT_AREA].astype(np.int64)
        big = areas >= self.config.min_region_px
        keep = np.zeros(n, bool)
        if prev is not None and self._prev_reach is not None:
            # overlap counted on every other row and column: 4x cheaper, and the reach
            # test below catches regions a sparse count might miss
            overlap = np.bincount(labels[::2, ::2][prev[::2, ::2]], minlength=n)[1:]
            cx, cy = self._prev_centroid
            dist = np.hypot(centroids[1:, 0] - cx, centroids[1:, 1] - cy)
            keep[1:] = big & ((overlap > 0) | (dist <= 1.25 * self._prev_reach + 10.0))
            if overlap.max() > 0:
                keep[1 + int(np.argmax(overlap))] = True
        if not keep.any() and self._seed_points:
            for x, y in self._seed_points:
                if 0 <= y < labels.shape[0] and 0 <= x < labels.shape[1] and labels[y, x] > 0:
                    keep[labels[y, x]] = True
        if not keep.any():
            best = int(np.argmax(areas))
            if big[best]:
                keep[1 + best] = True
        if keep.any():
            # centroid and reach (farthest bounding-box corner) of what is kept, for the
            # next frame, from the component statistics instead of the pixels
            k = np.flatnonzero(keep[1:])
            w = areas[k].astype(np.float64)
            c = (centroids[1 + k] * w[:, None]).sum(axis=0) / w.sum()
            x0, y0 = stats[1 + k, cv2.CC_STAT_LEFT], stats[1 + k, cv2.CC_STAT_TOP]
            x1 = x0 + stats[1 + k, cv2.CC_STAT_WIDTH]
            y1 = y0 + stats[1 + k, cv2.CC_STAT_HEIGHT]
            corners_x = np.concatenate([x0, x1]) - c[0]
            corners_y = np.concatenate([y0, y1]) - c[1]
            reach = np.sqrt(np.max(corners_x**2) + np.max(corners_y**2))
            self._next_shape = (float(c[0]), float(c[1]), float(reach))
        return keep[labels]

    def _depth_ok(self, depth: np.ndarray | None) -> np.ndarray | None:
        """Pixels inside the depth band or without depth; None when there is no reference."""
        if depth is None or self.depth_ref is None:
            return None
        if np.issubdtype(depth.dtype, np.integer):
            band = self.config.depth_band_m / self.config.depth_scale
            lo, hi = self.depth_ref - band, self.depth_ref + band
            inside = cv2.inRange(depth, max(1.0, lo), hi) > 0
            return inside | (depth == 0)
        d = depth.astype(np.float32, copy=False)
        band = self.config.depth_band_m
        inside = cv2.inRange(d, self.depth_ref - band, self.depth_ref + band) > 0
        return inside | ~(d > 0)  # NaN and non-positive depth mean "no depth"

    def _update_depth_ref(self, mask: np.ndarray, depth: np.ndarray | None) -> None:
        if depth is None or not mask.any():
            return
        z = depth[mask]
        z = z[z > 0] if np.issubdtype(z.dtype, np.integer) else z[np.isfinite(z) & (z > 0)]
        if z.size:
            self.depth_ref = float(np.median(z))

    def _learn(self, frame: Frame, mask: np.ndarray) -> None:
        cfg = self.config
        self.frames_seen += 1
        if self.frames_learnt < cfg.learn_frames:
            keep = 1.0
        elif cfg.adapt_every and self.frames_seen % cfg.adapt_every == 0:
            keep = cfg.adapt_keep
        else:
            return
        if np.count_nonzero(mask) < 4 * cfg.min_region_px:
            return  # too little cloth to learn from
        m8 = mask.astype(np.uint8)
        wide = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
        cloth = cv2.erode(m8, wide).astype(bool)  # boundary pixels mix both colours
        background = ~cv2.dilate(m8, wide).astype(bool)
        self.colour.learn(frame.color, cloth, background, self.seed + self.frames_seen, keep)
        self.frames_learnt += 1

    def _window(self, h: int, w: int) -> tuple[int, int, int, int] | None:
        """(y0, y1, x0, x1) around the last mask, or None for the whole frame."""
        if not self.config.roi or self.prev is None or self._prev_reach is None:
            return None
        cx, cy = self._prev_centroid
        # regions kept lie within 1.25 reach + 10 px (see _pick_region), plus the
        # morphology's reach so the cleaned mask inside is what the whole frame gives
        half = 1.25 * self._prev_reach + 10.0 + 2 * self.config.morph_px + 4
        y0, y1 = max(0, int(cy - half)), min(h, int(math.ceil(cy + half)) + 1)
        x0, x1 = max(0, int(cx - half)), min(w, int(math.ceil(cx + half)) + 1)
        if y1 <= y0 or x1 <= x0 or (y1 - y0) * (x1 - x0) > 0.6 * h * w:
            return None  # not worth it
        return y0, y1, x0, x1

    def _classify(self, frame: Frame, prev: np.ndarray | None) -> np.ndarray:
        h, w = frame.color.shape[:2]
        win = self._window(h, w) if prev is not None else None
        if win is not None:
            y0, y1, x0, x1 = win
            color = np.ascontiguousarray(frame.color[y0:y1, x0:x1])
            depth = None if frame.depth is None else frame.depth[y0:y1, x0:x1]
            prev_win = prev[y0:y1, x0:x1]
            candidates = self.colour.classify(color)
            ok = self._depth_ok(depth)
            if ok is not None:
                candidates &= ok
            part = self._pick_region(self._clean(candidates), prev_win, (x0, y0))
            inner_edges = (
                (y0 > 0 and part[0].any())
                or (y1 < h and part[-1].any())
                or (x0 > 0 and part[:, 0].any())
                or (x1 < w and part[:, -1].any())
            )
            if not inner_edges:
                mask = np.zeros((h, w), bool)
                mask[y0:y1, x0:x1] = part
                return mask
            self._next_shape = None  # the window cut the cloth: the whole frame decides
        candidates = self.colour.classify(frame.color)
        ok = self._depth_ok(frame.depth)
        if ok is not None:
            candidates &= ok
        return self._pick_region(self._clean(candidates), prev)

    def step(self, frame: Frame, prompt: Prompt | None = None) -> np.ndarray:
        """Mask of one frame; the first call (or any call before a model exists) bootstraps."""
        check_frame(frame)
        if self.colour.lut is None:
            rough = self._initial_mask(frame, prompt)
            self._accept_shape()
            self._learn(frame, rough)
            self._update_depth_ref(rough, frame.depth)
            # the bootstrap is coarse (a threshold against the border or box); classify
            # the same frame again with the colour model just learnt from it
            mask = self._classify(frame, rough) if self.colour.lut is not None else rough
        else:
            mask = self._classify(frame, self.prev)
            self._learn(frame, mask)
        self._update_depth_ref(mask, frame.depth)
        if mask.any():
            self.prev = mask
            self._accept_shape()
        return mask

    def _accept_shape(self) -> None:
        if self._next_shape is not None:
            cx, cy, self._prev_reach = self._next_shape
            self._prev_centroid = (cx, cy)
            self._next_shape = None


class ClassicalSegmenter(Segmenter):
    """The embedded default segmenter: no weights, ~ms per frame (see module docstring)."""

    name = "classical"

    def __init__(self, config: ClassicalConfig | None = None, seed: int = 0) -> None:
        self.config = config or ClassicalConfig()
        self.seed = seed

    def segment(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[np.ndarray]:
        tracker = ClassicalTracker(self.config, self.seed)
        for i, frame in enumerate(frames):
            if i == 0 and prompt is not None:
                h, w = check_frame(frame)
                prompt.check_inside(w, h)
            yield tracker.step(frame, prompt if i == 0 else None)

    def describe(self) -> dict[str, object]:
        from dataclasses import asdict

        return {"segmenter": self.name, "seed": self.seed, **asdict(self.config)}
