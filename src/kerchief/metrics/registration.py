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

Both paths compute in float32 (as ``rs.align`` does), from per-column and per-row tables of
the rays through the footprint corners (:func:`ray_tables`). Pinhole model only (no lens
distortion), as ``kerchief.types.Intrinsics`` has none.
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import numpy as np

from kerchief.errors import DataError
from kerchief.types import Intrinsics

# Footprint rectangles wider than this many colour pixels (a point grazing the colour
# camera's image plane) are skipped rather than smeared across the image.
MAX_FOOTPRINT_PX = 16
_UINT16_MAX = np.iinfo(np.uint16).max
# An overlap thinner than this (a footprint edge on a pixel edge, up to rounding) is none:
# 4 float32 ulps at 1000 px, above the rounding of a corner's few float32 operations (equal
# cameras still map one to one at 1920x1080), and small enough to leave rs.align's rounding
_OVERLAP_EPS_PX = 2.5e-4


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


def ray_tables(
    depth_k: Intrinsics,
    color_k: Intrinsics,
    rotation: np.ndarray,
    translation_m: np.ndarray,
    fill_splat_gaps: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The per-column and per-row terms of every depth pixel's point in the colour camera.

    A depth pixel ``(u, v)`` of ``raw`` units has colour-frame point ``(col[:, u] + row[v])
    * raw + t``, in units scaled so that its x/z and y/z are colour pixels from ``(cx, cy)``
    (``R``'s column 0 times the ray's x per column; column 1 times its y plus column 2 per
    row; each component times ``(fx, fy, 1)`` of the colour camera, ``t`` over the depth
    scale). With ``fill_splat_gaps`` the tables hold the footprint corners ``u - 1/2`` (W + 1
    columns, H + 1 rows: pixel u's far corner is column u + 1), else the centres. Computed in
    float64 and rounded to float32 once, for both paths. The last array: what turns a
    corner's x/z, y/z into the first and last colour pixel its footprint reaches (``cx +
    1/2 + eps``, ``cx - 1/2 - eps``, the same for y; for centres ``cx + 1/2``, ``cy + 1/2``,
    the nearest pixel by ``floor``).
    """
    r, t = _check_extrinsics(rotation, translation_m)
    half = 0.5 if fill_splat_gaps else 0.0
    extra = 1 if fill_splat_gaps else 0
    ray_x = (np.arange(depth_k.width + extra) - half - depth_k.cx) / depth_k.fx
    ray_y = (np.arange(depth_k.height + extra) - half - depth_k.cy) / depth_k.fy
    f = np.array([color_k.fx, color_k.fy, 1.0])
    col = (f * r[:, 0])[:, None] * ray_x
    row = (f * r[:, 1]) * ray_y[:, None] + f * r[:, 2]
    shift = f * t / depth_k.depth_scale
    if fill_splat_gaps:
        eps = _OVERLAP_EPS_PX
        k = [color_k.cx + 0.5 + eps, color_k.cx - 0.5 - eps]
        k += [color_k.cy + 0.5 + eps, color_k.cy - 0.5 - eps]
    else:
        k = [color_k.cx + 0.5, color_k.cy + 0.5]
    f32 = np.float32
    return col.astype(f32), np.ascontiguousarray(row, f32), shift.astype(f32), np.array(k, f32)


@functools.lru_cache(maxsize=8)
def _tables(depth_k, color_k, r_bytes, t_bytes, fill) -> tuple[np.ndarray, ...]:
    """:func:`ray_tables` once per calibration (they cost ~50 us a frame), read-only."""
    r = np.frombuffer(r_bytes).reshape(3, 3)
    tables = ray_tables(depth_k, color_k, r, np.frombuffer(t_bytes), fill)
    for table in tables:
        table.flags.writeable = False
    return tables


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
    col, row, t32, k = _tables(depth_k, color_k, r.tobytes(), t.tobytes(), bool(fill_splat_gaps))
    w, h = color_k.width, color_k.height
    if backend == "numba":
        from kerchief.metrics.registration_kernel import register

        # splat order: pixels this far apart have footprints 4 colour pixels apart (the
        # kernel's 64-bit min-stores then never wait on a partly overlapping store)
        stride = min(8, math.ceil(4.0 * depth_k.fx / color_k.fx))
        return register(depth, col, row, t32, k, w, h, bool(fill_splat_gaps),
                        z_frame == "color", MAX_FOOTPRINT_PX, stride)  # fmt: skip
    return _reference(depth, col, row, t32, k, w, h, fill_splat_gaps, z_frame == "color")


def _reference(depth, col, row, t, k, w, h, fill, z_colour) -> np.ndarray:
    """The NumPy reference of the compiled path: the same float32 operations, in order."""
    flat = depth.reshape(-1)
    idx = np.flatnonzero(flat > 0)
    out = np.zeros((h, w), dtype=np.uint16)
    if idx.size == 0:
        return out
    z = flat[idx].astype(np.float32)
    u, v = idx % depth.shape[1], idx // depth.shape[1]
    if fill:
        # the footprint's corners (u - 1/2, v - 1/2) and (u + 1/2, v + 1/2) at the pixel's z
        a = [(col[i, u] + row[v, i]) * z + t[i] for i in range(3)]
        b = [(col[i, u + 1] + row[v + 1, i]) * z + t[i] for i in range(3)]
        ok = (a[2] > 0) & (b[2] > 0)
        value = (a[2] + b[2]) * np.float32(0.5) if z_colour else z
        inv_a, inv_b = np.float32(1) / a[2][ok], np.float32(1) / b[2][ok]
        ua, va = a[0][ok] * inv_a, a[1][ok] * inv_a
        ub, vb = b[0][ok] * inv_b, b[1][ok] * inv_b
        # colour pixels whose square [x - 1/2, x + 1/2] overlaps the footprint box
        x0, x1 = np.floor(np.minimum(ua, ub) + k[0]), np.ceil(np.maximum(ua, ub) + k[1])
        y0, y1 = np.floor(np.minimum(va, vb) + k[2]), np.ceil(np.maximum(va, vb) + k[3])
    else:
        c = [(col[i, u] + row[v, i]) * z + t[i] for i in range(3)]
        ok = c[2] > 0
        value = c[2] if z_colour else z
        inv = np.float32(1) / c[2][ok]
        x0 = x1 = np.floor(c[0][ok] * inv + k[0])
        y0 = y1 = np.floor(c[1][ok] * inv + k[1])
    value = value[ok]
    # cut footprints to the image; drop what falls outside or is absurdly wide
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, w - 1), np.minimum(y1, h - 1)
    keep = (x0 <= x1) & (y0 <= y1) & (x1 - x0 < MAX_FOOTPRINT_PX) & (y1 - y0 < MAX_FOOTPRINT_PX)
    if not keep.any():
        return out
    x0i, y0i = x0[keep].astype(np.int64), y0[keep].astype(np.int64)
    span_x = (x1[keep] - x0[keep]).astype(np.int64)
    span_y = (y1[keep] - y0[keep]).astype(np.int64)
    units = np.clip(np.rint(value[keep]), 1, _UINT16_MAX).astype(np.int32)
    zbuf = np.full(h * w, _UINT16_MAX + 1, np.int32)  # nothing yet
    for dy in range(int(span_y.max()) + 1):
        for dx in range(int(span_x.max()) + 1):
            m = (span_x >= dx) & (span_y >= dy)
            np.minimum.at(zbuf, (y0i[m] + dy) * w + (x0i[m] + dx), units[m])
    out.reshape(-1)[:] = np.where(zbuf > _UINT16_MAX, 0, zbuf)
    return out
