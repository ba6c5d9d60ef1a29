"""A small pinhole renderer with a z-buffer, for the synthetic twin.

Triangles in camera coordinates (x right, y down, z forward, metres) are rasterised with
edge functions over their bounding boxes (vectorised NumPy per triangle) and
perspective-correct depth (1/z is linear in screen space). The result is the exact depth
of the nearest surface per pixel, which triangle it belongs to and, if asked, vertex
attributes interpolated perspective-correctly (the cloth's normals and material
coordinates, for shading and a printed pattern); noise is added afterwards by
:func:`noisy_depth` and :func:`shade`, so truth stays noise-free.
"""

from __future__ import annotations

import numpy as np

from kerchief.capture.manifest import IntrinsicsModel

NEAR_M = 0.05


def rasterize(
    tris_cam: np.ndarray, k: IntrinsicsModel, attrs: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """Depth (H, W) float32 metres (inf = background) and triangle id (H, W) int16 (-1);
    with ``attrs`` (T, 3, A) per-vertex values, also their (H, W, A) float32 image."""
    h, w = k.height, k.width
    depth = np.full((h, w), np.inf, dtype=np.float32)
    tri_id = np.full((h, w), -1, dtype=np.int16)
    tris = np.asarray(tris_cam, dtype=np.float64)
    attr_img = None
    if attrs is not None:
        attrs = np.asarray(attrs, dtype=np.float64)
        attr_img = np.zeros((h, w, attrs.shape[2]), dtype=np.float32)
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
        if attr_img is not None:
            zc = zpix[closer][:, None]
            a = attrs[t] / z[:, None]  # perspective-correct: attribute / z is linear
            val = (w0[closer][:, None] * a[0] + w1[closer][:, None] * a[1]
                   + w2[closer][:, None] * a[2]) * zc  # fmt: skip
            attr_img[y0 : y1 + 1, x0 : x1 + 1][closer] = val
    if attr_img is not None:
        return depth, tri_id, attr_img
    return depth, tri_id


def fan_triangles(contact: np.ndarray, x: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The cloth as 8 triangles (contact, particle i, particle i + 1), moved by ``offset``."""
    cam = np.vstack([contact[None, :], x]) + offset  # row 0: contact, 1..8: particles
    idx = np.arange(8)
    return np.stack([np.repeat(cam[:1], 8, axis=0), cam[1 + idx], cam[1 + (idx + 1) % 8]], axis=1)


def fan_attributes(
    tris_cam: np.ndarray,
    material_xy_m: np.ndarray,
    light_dir: np.ndarray,
    ambient: float,
    pattern: bool = False,
) -> np.ndarray:
    """Per-vertex (brightness[, material x]) of the 8-triangle fan (contact, particle i,
    i + 1): Lambert brightness ``ambient + (1 - ambient) |n . l|`` of the smooth vertex
    normals (the contact's: the mean of all faces, a particle's: of its two faces), so
    folds show as gradients; with ``pattern`` also the vertex's material x coordinate."""
    a, b, c = tris_cam[:, 0], tris_cam[:, 1], tris_cam[:, 2]
    face = np.cross(b - a, c - a)
    face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-12)
    light = np.asarray(light_dir, dtype=np.float64)
    light = light / np.linalg.norm(light)

    def bright(n: np.ndarray) -> np.ndarray:
        n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        return ambient + (1.0 - ambient) * np.abs(n @ light)

    vert = bright(face + np.roll(face, 1, axis=0))  # particle i touches faces i - 1 and i
    out = np.zeros((len(tris_cam), 3, 2 if pattern else 1))
    out[:, 0, 0] = bright(face.sum(axis=0))
    out[:, 1, 0] = vert
    out[:, 2, 0] = np.roll(vert, -1)
    if pattern:
        mx = np.asarray(material_xy_m, dtype=np.float64)[:, 0]
        out[:, 0, 1] = mx.mean()
        out[:, 1, 1] = mx
        out[:, 2, 1] = np.roll(mx, -1)
    return out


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
    """RGB uint8 image: flat-shaded fabric (``lambert`` per triangle) on a uniform background,
    plus Gaussian colour noise (``noise`` None: no noise). The twin itself uses
    :func:`shade_scene`; this is the simple form for synthetic tests and benchmarks."""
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


class SceneShader:
    """Colour frames of the twin's scene: a static textured background (a few pre-drawn noisy
    copies, one per frame at random) and the cloth shaded per pixel from its normals by a
    directional light plus ambient, optionally with printed stripes."""

    COPIES = 4

    def __init__(self, scene, background: np.ndarray, noise: NoiseBank | None, sigma: float):
        self.scene = scene
        self.noise = noise if sigma > 0 else None
        self.sigma = sigma
        self.fabric = np.asarray(scene.fabric_rgb, np.float32)
        self.pattern = np.asarray(scene.pattern_rgb, np.float32)
        if self.noise is None:
            self.backgrounds = [np.clip(np.rint(background), 0, 255).astype(np.uint8)]
        else:
            self.backgrounds = [
                np.clip(
                    np.rint(background + noise.window(noise.color) * (sigma / 1000.0)), 0, 255
                ).astype(np.uint8)
                for _ in range(self.COPIES)
            ]

    def __call__(self, tri_id: np.ndarray, attrs: np.ndarray) -> np.ndarray:
        rng = self.noise.rng if self.noise is not None else None
        pick = int(rng.integers(len(self.backgrounds))) if rng is not None else 0
        img = self.backgrounds[pick].copy()
        box = bounding_box(tri_id >= 0)
        if box is None:
            return img
        m = tri_id[box] >= 0
        a = attrs[box][m]  # (brightness[, material x]) per cloth pixel, from fan_attributes
        sc = self.scene
        lam = a[:, :1]
        if sc.pattern == "stripes":
            stripe = (np.floor(a[:, 1] / sc.pattern_period_m) % 2) == 0
            fabric = np.where(stripe[:, None], self.pattern, self.fabric) * lam
        else:
            fabric = self.fabric[None, :] * lam
        if self.noise is not None:
            fabric = fabric + self.noise.window(self.noise.color)[box][m] * (self.sigma / 1000.0)
        img[box][m] = np.clip(np.rint(fabric), 0, 255).astype(np.uint8)
        return img


def noisy_depth(
    depth_m: np.ndarray,
    noise: NoiseBank | None,
    depth_scale_m: float,
    sigma_per_m2: float = 0.0035,
    hole_fraction: float = 0.01,
    edge_hole_probability: float = 0.5,
    cloth: np.ndarray | None = None,
    extra_holes: np.ndarray | None = None,
) -> np.ndarray:
    """uint16 depth: noise with std ``sigma_per_m2 * Z^2`` (stereo), random and edge holes.

    Pixels with no surface (inf) read 0, as a depth camera reports no return. Edge holes
    fall on the border of ``cloth`` (default: of the finite pixels); ``extra_holes`` (the
    IR shadow) read 0 too.
    """
    out = np.zeros(depth_m.shape, np.uint16)
    valid_full = np.isfinite(depth_m)
    box = bounding_box(valid_full, grow=1)
    if box is None:
        return out
    valid = valid_full[box]
    z = np.where(valid, depth_m[box], 0.0).astype(np.float32)
    holes = ~valid
    if extra_holes is not None:
        holes |= extra_holes[box]
    if noise is not None:
        if sigma_per_m2 > 0:
            z += noise.window(noise.gauss)[box] * (sigma_per_m2 * z * z)
        u = noise.window(noise.uniform)[box]
        if hole_fraction > 0:
            holes |= u < hole_fraction
        if edge_hole_probability > 0:
            # stereo matching fails along depth discontinuities: the silhouette border
            fg = valid if cloth is None else cloth[box]
            edge = np.zeros_like(fg)
            edge[1:, :] |= fg[1:, :] != fg[:-1, :]
            edge[:, 1:] |= fg[:, 1:] != fg[:, :-1]
            holes |= edge & (u > 1.0 - edge_hole_probability)
    units = np.clip(np.rint(z / depth_scale_m), 0, 65535).astype(np.uint16)
    units[holes] = 0
    out[box] = units
    return out
