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


@numba.njit(cache=True, nogil=True)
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
    half = np.empty(3)
    for i in range(3):
        half[i] = r[i, 0] * hx + r[i, 1] * hy
    centre = np.empty(3)
    for v in range(depth.shape[0]):
        ray_y = (v - dk[3]) / dk[1]
        for u in range(depth.shape[1]):
            raw = depth[v, u]
            if raw <= 0:
                continue
            z = raw * scale
            ray_x = (u - dk[2]) / dk[0]
            for i in range(3):
                centre[i] = (r[i, 0] * ray_x + r[i, 1] * ray_y + r[i, 2]) * z + t[i]
            value = centre[2] if z_colour else z
            if fill:
                lo2, hi2 = centre[2] - half[2] * z, centre[2] + half[2] * z
                if not (centre[2] > 0 and lo2 > 0 and hi2 > 0):
                    continue
                ua = (centre[0] - half[0] * z) / lo2 * ck[0] + ck[2]
                va = (centre[1] - half[1] * z) / lo2 * ck[1] + ck[3]
                ub = (centre[0] + half[0] * z) / hi2 * ck[0] + ck[2]
                vb = (centre[1] + half[1] * z) / hi2 * ck[1] + ck[3]
                x0 = math.floor(min(ua, ub) - 0.5 + eps) + 1
                x1 = math.ceil(max(ua, ub) + 0.5 - eps) - 1
                y0 = math.floor(min(va, vb) - 0.5 + eps) + 1
                y1 = math.ceil(max(va, vb) + 0.5 - eps) - 1
            else:
                if not centre[2] > 0:
                    continue
                x0 = math.floor(centre[0] / centre[2] * ck[0] + ck[2] + 0.5)
                y0 = math.floor(centre[1] / centre[2] * ck[1] + ck[3] + 0.5)
                x1, y1 = x0, y0
            x0, y0 = max(x0, 0.0), max(y0, 0.0)
            x1, y1 = min(x1, w - 1.0), min(y1, h - 1.0)
            if x0 > x1 or y0 > y1 or x1 - x0 >= max_footprint or y1 - y0 >= max_footprint:
                continue
            for y in range(int(y0), int(y1) + 1):
                row = y * w
                for x in range(int(x0), int(x1) + 1):
                    if value < zbuf[row + x]:
                        zbuf[row + x] = value
    return zbuf
