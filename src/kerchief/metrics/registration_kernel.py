"""The compiled path of :func:`kerchief.metrics.registration.register_depth_to_color`.

One pass over the depth pixels does what the NumPy reference does with whole-array passes
(deproject, transform, project the pixel's footprint, z-buffer), without the temporary
arrays and ``np.minimum.at``'s per-element cost. The arithmetic follows the reference
operation for operation; tests/test_metrics_registration.py holds the two paths equal.
"""

from __future__ import annotations

import math

import numba
import numpy as np


# error_model="numpy": no zero-division checks in the loop (inputs are validated before)
@numba.njit(cache=True, nogil=True, error_model="numpy")
def zbuffer(
    depth: np.ndarray,  # (H_d, W_d) integer depth units
    dk: np.ndarray,  # depth fx, fy, cx, cy
    ck: np.ndarray,  # colour fx, fy, cx, cy
    size: np.ndarray,  # colour width, height
    r: np.ndarray,  # (3, 3)
    t: np.ndarray,  # (3,)
    scale: float,
    fill: bool,
    z_colour: bool,
    eps: float,
    max_footprint: int,
) -> np.ndarray:
    """The nearest surface's z per colour pixel (inf where none), flattened (H_c * W_c)."""
    w, h = size[0], size[1]
    zbuf = np.full(h * w, np.inf)
    hx, hy = 0.5 / dk[0], 0.5 / dk[1]
    h0 = r[0, 0] * hx + r[0, 1] * hy
    h1 = r[1, 0] * hx + r[1, 1] * hy
    h2 = r[2, 0] * hx + r[2, 1] * hy
    fxc, fyc, cxc, cyc = ck[0], ck[1], ck[2], ck[3]
    for v in range(depth.shape[0]):
        ray_y = (v - dk[3]) / dk[1]
        # per row: R (ray_x, ray_y, 1) = a * ray_x + b
        b0 = r[0, 1] * ray_y + r[0, 2]
        b1 = r[1, 1] * ray_y + r[1, 2]
        b2 = r[2, 1] * ray_y + r[2, 2]
        for u in range(depth.shape[1]):
            raw = depth[v, u]
            if raw <= 0:
                continue
            z = raw * scale
            ray_x = (u - dk[2]) / dk[0]
            c0 = (r[0, 0] * ray_x + b0) * z + t[0]
            c1 = (r[1, 0] * ray_x + b1) * z + t[1]
            c2 = (r[2, 0] * ray_x + b2) * z + t[2]
            value = c2 if z_colour else z
            if fill:
                lo2, hi2 = c2 - h2 * z, c2 + h2 * z
                if not (c2 > 0 and lo2 > 0 and hi2 > 0):
                    continue
                inv_lo, inv_hi = 1.0 / lo2, 1.0 / hi2
                ua = (c0 - h0 * z) * inv_lo * fxc + cxc
                va = (c1 - h1 * z) * inv_lo * fyc + cyc
                ub = (c0 + h0 * z) * inv_hi * fxc + cxc
                vb = (c1 + h1 * z) * inv_hi * fyc + cyc
                x0 = int(math.floor(min(ua, ub) - 0.5 + eps)) + 1
                x1 = int(math.ceil(max(ua, ub) + 0.5 - eps)) - 1
                y0 = int(math.floor(min(va, vb) - 0.5 + eps)) + 1
                y1 = int(math.ceil(max(va, vb) + 0.5 - eps)) - 1
            else:
                if not c2 > 0:
                    continue
                inv = 1.0 / c2
                x0 = int(math.floor(c0 * inv * fxc + cxc + 0.5))
                y0 = int(math.floor(c1 * inv * fyc + cyc + 0.5))
                x1, y1 = x0, y0
            x0, y0 = max(x0, 0), max(y0, 0)
            x1, y1 = min(x1, w - 1), min(y1, h - 1)
            if x0 > x1 or y0 > y1 or x1 - x0 >= max_footprint or y1 - y0 >= max_footprint:
                continue
            for y in range(y0, y1 + 1):
                row = y * w
                for x in range(x0, x1 + 1):
                    if value < zbuf[row + x]:
                        zbuf[row + x] = value
    return zbuf


@numba.njit(cache=True, nogil=True, error_model="numpy")
def to_units(zbuf: np.ndarray, h: int, w: int, scale: float) -> np.ndarray:
    """z-buffer (metres, inf = none) -> uint16 depth units (0 = none), rounded half to even
    like ``np.rint``, clipped to 1..65535."""
    out = np.zeros(h * w, dtype=np.uint16)
    for i in range(h * w):
        z = zbuf[i]
        if z < np.inf:
            q = np.rint(z / scale)
            out[i] = 1 if q < 1 else (65535 if q > 65535 else np.uint16(q))
    return out.reshape(h, w)
