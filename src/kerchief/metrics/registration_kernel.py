"""The compiled path of :func:`kerchief.metrics.registration.register_depth_to_color`.

Per depth row, two loops:

1. a branch-free loop over the row (selects only, so LLVM packs it into AVX vectors: see
   ``tests/metrics/test_registration_kernel_vectorises.py``) that turns each pixel into its
   footprint rectangle in the colour grid and its z in depth units: ``p' = z * (R ray) + t``
   with ``R ray`` split into a per-column and a per-row table (no division per pixel for the
   ray), the two footprint corners at the pixel's own depth, two reciprocals;
2. the splat: a fixed 3x3 masked min (a D435's footprint spans at most 3 colour pixels per
   axis, so the usual pixel takes no data-dependent branch) into the z-buffer, which becomes
   the result; wider footprints, and those whose 3x3 block would cross the image's right or
   bottom edge, by the general loop.

The z-buffer holds depth units minus one in uint16 (65535 = nothing): rounding and
clipping are monotone, so the minimum of rounded values is the rounded minimum the NumPy
reference computes, and ``+ 1`` with uint16 wrap-around turns "nothing" into 0.
The arithmetic follows the reference operation for operation;
tests/metrics/test_metrics_registration.py holds the two paths equal.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_NONE = np.uint16(0xFFFF)  # z-buffer: no surface yet (units - 1 never reaches it)


# error_model="numpy": no zero-division checks in the loops (inputs are validated before)
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _store(u, x0, y0, x1, y1, ok, value, w, h, inv_scale, max_footprint, x0s, y0s, sxs, sys_, qs):
    """Cut pixel u's footprint to the image and store it with its z in units - 1."""
    # the outer bounds only keep the int32 conversion in range and change no decision (a
    # cut footprint is empty exactly when it was before)
    wf, hf = float(w), float(h)
    x0, y0 = min(max(x0, 0.0), wf), min(max(y0, 0.0), hf)
    x1, y1 = max(min(x1, wf - 1.0), -1.0), max(min(y1, hf - 1.0), -1.0)
    sx, sy = x1 - x0, y1 - y0
    ok = ok & (sx >= 0) & (sy >= 0) & (sx < max_footprint) & (sy < max_footprint)
    q = np.rint((value if ok else 1.0) * inv_scale)
    q = min(max(q, 1.0), 65535.0) - 1.0
    x0s[u] = np.int32(x0)
    y0s[u] = np.int32(y0)
    sxs[u] = np.int32(sx) if ok else np.int32(-1)
    sys_[u] = np.int32(sy)
    qs[u] = np.uint16(q)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _boxes(raw_row, ax0, ax1, ax2, b, t, hz, ck, w, h, scale, z_colour, eps, max_footprint,
           x0s, y0s, sxs, sys_, qs):  # fmt: skip
    """Each pixel of a depth row -> the colour pixels its footprint overlaps, and its z.

    raw_row (W_d,) depth units; ax0..2 (W_d,) R[i, 0] * ray_x per column; b (3,)
    R[:, 1] * ray_y + R[:, 2] for this row; hz (3,) R (0.5/fx, 0.5/fy, 0), the footprint's
    half-diagonal per unit z. Out, per pixel: first colour column and row (int32), columns
    and rows - 1 (-1 columns: nothing to splat), z in depth units - 1 (uint16).
    """
    fxc, fyc, cxc, cyc = ck[0], ck[1], ck[2], ck[3]
    inv_scale = 1.0 / scale
    for u in range(raw_row.shape[0]):
        raw = raw_row[u]
        z = raw * scale
        c0 = (ax0[u] + b[0]) * z + t[0]
        c1 = (ax1[u] + b[1]) * z + t[1]
        c2 = (ax2[u] + b[2]) * z + t[2]
        lo2, hi2 = c2 - hz[2] * z, c2 + hz[2] * z
        ok = (raw > 0) & (c2 > 0) & (lo2 > 0) & (hi2 > 0)
        inv_lo = 1.0 / (lo2 if ok else 1.0)  # a harmless divisor where the pixel is dropped
        inv_hi = 1.0 / (hi2 if ok else 1.0)
        ua = (c0 - hz[0] * z) * inv_lo * fxc + cxc
        va = (c1 - hz[1] * z) * inv_lo * fyc + cyc
        ub = (c0 + hz[0] * z) * inv_hi * fxc + cxc
        vb = (c1 + hz[1] * z) * inv_hi * fyc + cyc
        x0 = math.floor(min(ua, ub) - 0.5 + eps) + 1.0
        x1 = math.ceil(max(ua, ub) + 0.5 - eps) - 1.0
        y0 = math.floor(min(va, vb) - 0.5 + eps) + 1.0
        y1 = math.ceil(max(va, vb) + 0.5 - eps) - 1.0
        value = c2 if z_colour else z
        _store(u, x0, y0, x1, y1, ok, value, w, h, inv_scale, max_footprint, x0s, y0s, sxs,
               sys_, qs)  # fmt: skip


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _centres(raw_row, ax0, ax1, ax2, b, t, ck, w, h, scale, z_colour, max_footprint,
             x0s, y0s, sxs, sys_, qs):  # fmt: skip
    """As :func:`_boxes`, each pixel's centre alone (``fill_splat_gaps=False``)."""
    fxc, fyc, cxc, cyc = ck[0], ck[1], ck[2], ck[3]
    inv_scale = 1.0 / scale
    for u in range(raw_row.shape[0]):
        raw = raw_row[u]
        z = raw * scale
        c0 = (ax0[u] + b[0]) * z + t[0]
        c1 = (ax1[u] + b[1]) * z + t[1]
        c2 = (ax2[u] + b[2]) * z + t[2]
        ok = (raw > 0) & (c2 > 0)
        inv = 1.0 / (c2 if ok else 1.0)
        x0 = math.floor(c0 * inv * fxc + cxc + 0.5)
        y0 = math.floor(c1 * inv * fyc + cyc + 0.5)
        value = c2 if z_colour else z
        _store(u, x0, y0, x0, y0, ok, value, w, h, inv_scale, max_footprint, x0s, y0s, sxs,
               sys_, qs)  # fmt: skip


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _splat(
    zbuf: np.ndarray,  # (H_c * W_c,) uint16
    w: int,
    h: int,
    x0s: np.ndarray,
    y0s: np.ndarray,
    sxs: np.ndarray,
    sys_: np.ndarray,
    qs: np.ndarray,
) -> None:
    # unsigned indices: no negative-index wrap-around code in the loop (all are >= 0)
    ustride = np.uint64(w)
    for u in range(x0s.shape[0]):
        sx, sy = sxs[u], sys_[u]
        if sx < 0:
            continue
        q = qs[u]
        base = np.uint64(y0s[u]) * ustride + np.uint64(x0s[u])
        if sx <= 2 and sy <= 2 and x0s[u] + 2 < w and y0s[u] + 2 < h:
            # the 3x3 block lies inside the image: min with "nothing" outside the footprint (a no-op) and an unconditional store:
            # no branch on the (random) depth order
            q1 = q if sx >= 1 else _NONE
            q2 = q if sx >= 2 else _NONE
            for dy in range(3):
                if dy > sy:
                    break
                row = base + np.uint64(dy) * ustride
                zbuf[row] = min(zbuf[row], q)
                zbuf[row + np.uint64(1)] = min(zbuf[row + np.uint64(1)], q1)
                zbuf[row + np.uint64(2)] = min(zbuf[row + np.uint64(2)], q2)
        else:
            for dy in range(sy + 1):
                row = base + np.uint64(dy) * ustride
                for dx in range(sx + 1):
                    i = row + np.uint64(dx)
                    zbuf[i] = min(zbuf[i], q)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def register(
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
    """Registered depth, uint16 (H_c, W_c), 0 where no depth pixel lands."""
    w, h = size[0], size[1]
    hd, wd = depth.shape
    zbuf = np.full(h * w, _NONE, dtype=np.uint16)
    ax = np.empty((3, wd))
    for u in range(wd):
        ray_x = (u - dk[2]) / dk[0]
        for i in range(3):
            ax[i, u] = r[i, 0] * ray_x
    hx, hy = 0.5 / dk[0], 0.5 / dk[1]
    hz = np.empty(3)
    b = np.empty(3)
    for i in range(3):
        hz[i] = r[i, 0] * hx + r[i, 1] * hy
    x0s, y0s = np.empty(wd, np.int32), np.empty(wd, np.int32)
    sxs, sys_ = np.empty(wd, np.int32), np.empty(wd, np.int32)
    qs = np.empty(wd, np.uint16)
    for v in range(hd):
        ray_y = (v - dk[3]) / dk[1]
        for i in range(3):
            b[i] = r[i, 1] * ray_y + r[i, 2]
        if fill:
            _boxes(depth[v], ax[0], ax[1], ax[2], b, t, hz, ck, w, h, scale, z_colour, eps,
                   max_footprint, x0s, y0s, sxs, sys_, qs)  # fmt: skip
        else:
            _centres(depth[v], ax[0], ax[1], ax[2], b, t, ck, w, h, scale, z_colour,
                     max_footprint, x0s, y0s, sxs, sys_, qs)  # fmt: skip
        _splat(zbuf, w, h, x0s, y0s, sxs, sys_, qs)
    for i in range(h * w):
        zbuf[i] += np.uint16(1)  # 65535 (nothing) wraps to 0
    return zbuf.reshape(h, w)
