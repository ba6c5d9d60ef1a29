"""Depth registered to the colour camera: depth pixels re-drawn in the colour camera's grid.

A D4xx camera's depth and colour come from two sensors with different intrinsics, a
~15 mm baseline and a slight rotation. A mask drawn on the colour image can only be
measured on depth that has been moved into the colour camera's pixel grid first:

1. each valid depth pixel ``(u, v)`` with depth ``z`` (depth units x ``depth_scale``) is
   deprojected with the depth intrinsics: ``p = z * ((u - cx)/fx, (v - cy)/fy, 1)``;
2. moved into the colour camera's frame: ``q = R p + t`` (``rotation``, ``translation_m``:
   librealsense's depth-to-colour extrinsics, whose ``rotation`` is stored column-major:
   ``R = np.reshape(ext.rotation, (3, 3)).T``);
3. projected with the colour intrinsics, and written there as ``q_z``, the distance along
   the *colour* camera's axis (what ``Z**2 / (fx * fy)`` per-pixel areas need);
4. where several depth pixels land on one colour pixel the nearest surface wins (a
   z-buffer on ``q_z``); colour pixels that no depth pixel reaches stay 0 (holes stay holes).

Splat gaps: a colour camera usually has the longer focal length (D435 at 640x480: fx 613
against 390), so one depth pixel spans ~1.6 colour pixels and centres alone
(``fill_splat_gaps=False``: each depth pixel writes the one colour pixel nearest to its
projected centre) leave a regular lattice of empty rows and columns. With
``fill_splat_gaps`` (default) each depth pixel covers its *footprint* instead, as
``rs.align`` does: the pixel's corners ``(u - 0.5, v - 0.5)`` and ``(u + 0.5, v + 0.5)`` are
projected at the pixel's own depth, and every colour pixel whose square overlaps the box
between them gets the pixel's depth. A colour pixel only partly covered by a surface thus
takes that surface's depth: an edge grows by less than one colour pixel, a hole shrinks
by less than one pixel on each side, and nothing is interpolated between depth pixels
(a footprint keeps its own pixel's depth, so a hole is never bridged across a depth step).
That is ``rs.align``'s ``int(x + 0.5)`` rounding of the two corners, except that a corner
exactly on a pixel edge does not reach the next pixel (so equal cameras map one to one).
Unlike ``rs.align`` a footprint cut by the image border keeps its inside part, and the
value stored is ``q_z`` (colour frame) where ``rs.align`` stores the depth sensor's ``z``
unchanged (``z_frame="depth"`` does the same); the two differ by ``(R[2] . p + t_z) - z``,
about 1.3 % of the lateral offset on a D435 (0.74 deg rotation about y).

Pinhole model only (no lens distortion), as ``kerchief.types.Intrinsics`` has none.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from kerchief.errors import DataError
from kerchief.types import Intrinsics

# Footprint rectangles wider than this many colour pixels (a point grazing the colour
# camera's image plane) are skipped rather than smeared across the image.
MAX_FOOTPRINT_PX = 16
_UINT16_MAX = np.iinfo(np.uint16).max
# An overlap thinner than this (a footprint edge on a pixel edge, up to rounding) is none.
_OVERLAP_EPS_PX = 1e-6


def _check_extrinsics(rotation: np.ndarray, translation_m: np.ndarray) -> tuple[np.ndarray, ...]:
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation_m, dtype=np.float64).reshape(-1)
    if r.shape != (3, 3) or t.shape != (3,):
        raise DataError(
            f"extrinsics need a 3x3 rotation and 3 translations, got {r.shape} and {t.shape}"
        )
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise DataError("extrinsics contain a non-finite value")
    return r, t


def needs_registration(
    depth_k: Intrinsics,
    color_k: Intrinsics,
    rotation: np.ndarray,
    translation_m: np.ndarray,
    rotation_tol: float = 1e-6,
    translation_tol_m: float = 1e-6,
) -> bool:
    """True unless depth already lies in the colour camera's grid.

    That is: same size and pinhole intrinsics (within 1e-6 px) and identity extrinsics
    (within ``rotation_tol`` per matrix entry and ``translation_tol_m``). The depth scale
    does not matter: registration keeps the depth units.
    """
    r, t = _check_extrinsics(rotation, translation_m)
    if (depth_k.width, depth_k.height) != (color_k.width, color_k.height):
        return True
    for name in ("fx", "fy", "cx", "cy"):
        if abs(getattr(depth_k, name) - getattr(color_k, name)) > 1e-6:
            return True
    if np.max(np.abs(r - np.eye(3))) > rotation_tol:
        return True
    return bool(np.max(np.abs(t)) > translation_tol_m)


def _uv(q: np.ndarray, k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates of points ``q`` (3, N) in a camera with intrinsics ``k``."""
    inv = 1.0 / q[2]  # one reciprocal, as the compiled path computes it
    return q[0] * inv * k.fx + k.cx, q[1] * inv * k.fy + k.cy


def register_depth_to_color(
    depth: np.ndarray,
    depth_k: Intrinsics,
    color_k: Intrinsics,
    rotation: np.ndarray,
    translation_m: np.ndarray,
    fill_splat_gaps: bool = True,
    z_frame: Literal["color", "depth"] = "color",
    backend: Literal["numba", "numpy"] = "numba",
) -> np.ndarray:
    """Depth (uint16, units of ``depth_k.depth_scale``) re-drawn in the colour camera's grid.

    ``depth`` has shape ``(depth_k.height, depth_k.width)``; the result has shape
    ``(color_k.height, color_k.width)``, dtype uint16, the same units, 0 = no depth. See the
    module docstring for the method and exactly what ``fill_splat_gaps`` adds.
    ``z_frame="depth"`` stores (and z-buffers) the depth sensor's own ``z`` as ``rs.align``
    does, instead of the distance along the colour camera's axis. ``backend``: the compiled
    single pass (default) or the NumPy reference it is tested against.
    """
    depth = np.asarray(depth)
    if depth.shape != (depth_k.height, depth_k.width):
        raise DataError(
            f"depth image has shape {depth.shape}, its intrinsics say "
            f"{depth_k.height}x{depth_k.width} (height x width)"
        )
    if not np.issubdtype(depth.dtype, np.integer):
        raise DataError(f"depth to register must be integer depth units, got {depth.dtype}")
    if z_frame not in ("color", "depth"):
        raise DataError(f"z_frame must be 'color' or 'depth', got {z_frame!r}")
    if backend not in ("numba", "numpy"):
        raise DataError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    r, t = _check_extrinsics(rotation, translation_m)
    scale = float(depth_k.depth_scale)
    w, h = color_k.width, color_k.height
    if backend == "numba":
        from kerchief.metrics.registration_kernel import register

        return register(
            depth, np.array([depth_k.fx, depth_k.fy, depth_k.cx, depth_k.cy], np.float64),
            np.array([color_k.fx, color_k.fy, color_k.cx, color_k.cy], np.float64),
            np.array([w, h], np.int64), r, t, scale, bool(fill_splat_gaps), z_frame == "color",
            _OVERLAP_EPS_PX, MAX_FOOTPRINT_PX,
        )  # fmt: skip
    flat = depth.reshape(-1)
    idx = np.flatnonzero(flat > 0)
    out = np.zeros((h, w), dtype=np.uint16)
    if idx.size == 0:
        return out
    z = flat[idx].astype(np.float64) * scale
    # rays through the pixel centres, one value per column and per row
    ray_x = ((np.arange(depth_k.width) - depth_k.cx) / depth_k.fx)[idx % depth_k.width]
    ray_y = ((np.arange(depth_k.height) - depth_k.cy) / depth_k.fy)[idx // depth_k.width]
    # q = R (z * ray) + t per component, shape (3, N) (faster than an (N,3) @ (3,3)); the
    # row term is summed first, as the compiled path keeps it per row
    centre = np.empty((3, idx.size))
    for i in range(3):
        centre[i] = (r[i, 0] * ray_x + (r[i, 1] * ray_y + r[i, 2])) * z + t[i]
    value = centre[2] if z_frame == "color" else z
    if fill_splat_gaps:
        # corners (u -/+ 0.5, v -/+ 0.5) at the same depth: q -/+ z * R (0.5/fx, 0.5/fy, 0)
        half = r[:, 0] * (0.5 / depth_k.fx) + r[:, 1] * (0.5 / depth_k.fy)
        step = half[:, None] * z
        lo, hi = centre - step, centre + step
        ok = (centre[2] > 0) & (lo[2] > 0) & (hi[2] > 0)
        lo, hi, value = lo[:, ok], hi[:, ok], value[ok]
        ua, va = _uv(lo, color_k)
        ub, vb = _uv(hi, color_k)
        # colour pixels whose square [x - 0.5, x + 0.5] overlaps the footprint box
        x0 = np.floor(np.minimum(ua, ub) - 0.5 + _OVERLAP_EPS_PX) + 1
        x1 = np.ceil(np.maximum(ua, ub) + 0.5 - _OVERLAP_EPS_PX) - 1
        y0 = np.floor(np.minimum(va, vb) - 0.5 + _OVERLAP_EPS_PX) + 1
        y1 = np.ceil(np.maximum(va, vb) + 0.5 - _OVERLAP_EPS_PX) - 1
    else:
        ok = centre[2] > 0
        uc, vc = _uv(centre[:, ok], color_k)
        x0, y0 = np.floor(uc + 0.5), np.floor(vc + 0.5)
        x1, y1, value = x0, y0, value[ok]
    # cut footprints to the image; drop what falls outside or is absurdly wide
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, w - 1), np.minimum(y1, h - 1)
    keep = (x0 <= x1) & (y0 <= y1) & (x1 - x0 < MAX_FOOTPRINT_PX) & (y1 - y0 < MAX_FOOTPRINT_PX)
    if not keep.any():
        return out
    x0i, y0i = x0[keep].astype(np.int64), y0[keep].astype(np.int64)
    span_x = (x1[keep] - x0[keep]).astype(np.int64)
    span_y = (y1[keep] - y0[keep]).astype(np.int64)
    value = value[keep]
    zbuf = np.full(h * w, np.inf)
    for dy in range(int(span_y.max()) + 1):
        for dx in range(int(span_x.max()) + 1):
            m = (span_x >= dx) & (span_y >= dy)
            np.minimum.at(zbuf, (y0i[m] + dy) * w + (x0i[m] + dx), value[m])
    return _to_units(zbuf, h, w, scale)


def _to_units(zbuf: np.ndarray, h: int, w: int, scale: float) -> np.ndarray:
    out = np.zeros((h, w), dtype=np.uint16)
    hit = np.isfinite(zbuf)
    out.reshape(-1)[hit] = np.clip(np.rint(zbuf[hit] * (1.0 / scale)), 1, _UINT16_MAX).astype(
        np.uint16
    )
    return out
