"""A small pinhole renderer with a z-buffer, for the synthetic twin.

Triangles in camera coordinates (x right, y down, z forward, metres) are rasterised with
edge functions over their bounding boxes (vectorised NumPy per triangle) and
perspective-correct depth (1/z is linear in screen space). The result is the exact depth
of the nearest surface per pixel and which triangle it belongs to; noise is added
afterwards by :func:`noisy_depth` and :func:`shade`, so truth stays noise-free.
"""

from __future__ import annotations

import numpy as np

from kerchief.capture.manifest import IntrinsicsModel

NEAR_M = 0.05


def rasterize(tris_cam: np.ndarray, k: IntrinsicsModel) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 metres (inf = background) and triangle id (H, W) int16 (-1)."""
    h, w = k.height, k.width
    depth = np.full((h, w), np.inf, dtype=np.float32)
    tri_id = np.full((h, w), -1, dtype=np.int16)
    tris = np.asarray(tris_cam, dtype=np.float64)
    for t, tri in enumerate(tris):
        z = tri[:, 2]
        if np.any(z <= NEAR_M):  # behind or at the camera: not drawn (never happens in the twin)
            continue
        u = k.fx * tri[:, 0] / z + k.cx
        v = k.fy * tri[:, 1] / z + k.cy
        x0, x1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())), w - 1)
        y0, y1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())), h - 1)
        if x0 > x1 or y0 > y1:
            continue
        area = (u[1] - u[0]) * (v[2] - v[0]) - (u[2] - u[0]) * (v[1] - v[0])
        if abs(area) < 1e-12:
            continue
        px = np.arange(x0, x1 + 1, dtype=np.float64)[None, :]
        py = np.arange(y0, y1 + 1, dtype=np.float64)[:, None]
        # barycentric weights of pixel centres (pixel (i, j) has its centre at (i, j))
        w0 = ((u[1] - px) * (v[2] - py) - (u[2] - px) * (v[1] - py)) / area
        w1 = ((u[2] - px) * (v[0] - py) - (u[0] - px) * (v[2] - py)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        if not inside.any():
            continue
        zpix = 1.0 / (w0 / z[0] + w1 / z[1] + w2 / z[2])
        sub_d = depth[y0 : y1 + 1, x0 : x1 + 1]
        closer = inside & (zpix < sub_d)
        sub_d[closer] = zpix[closer]
        tri_id[y0 : y1 + 1, x0 : x1 + 1][closer] = t
    return depth, tri_id


def triangle_shading(tris_cam: np.ndarray) -> np.ndarray:
    """Lambert factor per triangle for a light at the camera: |cos(normal, view)|."""
    a, b, c = tris_cam[:, 0], tris_cam[:, 1], tris_cam[:, 2]
    n = np.cross(b - a, c - a)
    centre = (a + b + c) / 3.0
    norm = np.linalg.norm(n, axis=1) * np.linalg.norm(centre, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.sum(n * centre, axis=1)) / norm
    return np.nan_to_num(cos, nan=0.0)


class NoiseBank:
    """Pre-drawn noise larger than a frame; each frame takes a randomly shifted window.

    Drawing fresh Gaussian noise for a 640x480x3 frame costs more than rendering it; a
    seeded bank with per-frame random offsets keeps the twin real-time while the noise a
    frame sees still changes every frame.
    """

    MARGIN = 64

    def __init__(self, height: int, width: int, seed: int) -> None:
        m = self.MARGIN
        rng = np.random.default_rng([seed, 99])
        self.rng = rng
        self.color = np.rint(rng.standard_normal((height + m, width + m, 3)) * 1000).astype(
            np.int16
        )
        self.gauss = rng.standard_normal((height + m, width + m)).astype(np.float32)
        self.uniform = rng.random((height + m, width + m), dtype=np.float32)
        self.h, self.w = height, width

    def window(self, arr: np.ndarray) -> np.ndarray:
        dy, dx = self.rng.integers(0, self.MARGIN, 2)
        return arr[dy : dy + self.h, dx : dx + self.w]

    def background(self, rgb: tuple[int, int, int], sigma: float) -> np.ndarray:
        """A noisy uniform background bank (uint8), built once per colour and sigma."""
        key = (tuple(rgb), float(sigma))
        if getattr(self, "_bg_key", None) != key:
            bg = np.asarray(rgb, np.float32)[None, None, :] + self.color * (sigma / 1000.0)
            self._bg = np.clip(np.rint(bg), 0, 255).astype(np.uint8)
            self._bg_key = key
        return self._bg


def bounding_box(mask: np.ndarray, grow: int = 0) -> tuple[slice, slice] | None:
    """Slices of the smallest box holding every True pixel (grown by ``grow``), or None."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    h, w = mask.shape
    return (
        slice(max(rows[0] - grow, 0), min(rows[-1] + 1 + grow, h)),
        slice(max(cols[0] - grow, 0), min(cols[-1] + 1 + grow, w)),
    )


def shade(
    tri_id: np.ndarray,
    lambert: np.ndarray,
    noise: NoiseBank | None,
    fabric_rgb: tuple[int, int, int] = (200, 28, 36),
    background_rgb: tuple[int, int, int] = (16, 16, 20),
    noise_sigma: float = 4.0,
) -> np.ndarray:
    """RGB uint8 image: shaded red fabric on a dark background, plus Gaussian colour noise.

    ``noise`` supplies unit Gaussian noise (scaled by ``noise_sigma``); None: no noise.
    Only the cloth's bounding box is computed per frame; the background is a window of a
    pre-drawn noisy background.
    """
    h, w = tri_id.shape
    noisy = noise is not None and noise_sigma > 0
    if noisy:
        img = noise.window(noise.background(background_rgb, noise_sigma)).copy()
    else:
        img = np.empty((h, w, 3), np.uint8)
        img[:] = background_rgb
    box = bounding_box(tri_id >= 0)
    if box is None:
        return img
    factor = 0.35 + 0.65 * np.asarray(lambert, np.float32)
    palette = np.asarray(fabric_rgb, np.float32)[None, :] * factor[:, None]
    sub = tri_id[box]
    m = sub >= 0
    fabric = palette[sub[m]]
    if noisy:
        fabric = fabric + noise.window(noise.color)[box][m] * (noise_sigma / 1000.0)
    img[box][m] = np.clip(np.rint(fabric), 0, 255).astype(np.uint8)
    return img


def noisy_depth(
    depth_m: np.ndarray,
    noise: NoiseBank | None,
    depth_scale_m: float,
    sigma_per_m2: float = 0.0035,
    hole_fraction: float = 0.01,
    edge_hole_probability: float = 0.5,
) -> np.ndarray:
    """uint16 depth: noise with std ``sigma_per_m2 * Z^2`` (stereo), random and edge holes.

    Pixels with no surface (inf) read 0, as a depth camera reports no return.
    """
    out = np.zeros(depth_m.shape, np.uint16)
    valid_full = np.isfinite(depth_m)
    box = bounding_box(valid_full, grow=1)
    if box is None:
        return out
    valid = valid_full[box]
    z = np.where(valid, depth_m[box], 0.0).astype(np.float32)
    holes = ~valid
    if noise is not None:
        if sigma_per_m2 > 0:
            z += noise.window(noise.gauss)[box] * (sigma_per_m2 * z * z)
        u = noise.window(noise.uniform)[box]
        if hole_fraction > 0:
            holes |= u < hole_fraction
        if edge_hole_probability > 0:
            # stereo matching fails along depth discontinuities: the silhouette border
            edge = np.zeros_like(valid)
            edge[1:, :] |= valid[1:, :] != valid[:-1, :]
            edge[:, 1:] |= valid[:, 1:] != valid[:, :-1]
            holes |= edge & (u > 1.0 - edge_hole_probability)
    units = np.clip(np.rint(z / depth_scale_m), 0, 65535).astype(np.uint16)
    units[holes] = 0
    out[box] = units
    return out
