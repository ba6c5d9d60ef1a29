"""The compiled path of :func:`kerchief.metrics.registration.register_depth_to_color`.

Per depth row, two loops:

1. a branch-free float32 loop over the row (selects only, so LLVM packs it 16 lanes to an
   AVX-512 register: see ``tests/metrics/test_registration_kernel_vectorises.py``) that
   turns each pixel into its footprint rectangle in the colour grid and its z in depth
   units. The two footprint corners are ``p = (col[u] + row[v]) * raw + t`` with tables
   that already hold the corner rays through ``R``, the colour focal lengths and the depth
   scale (:func:`kerchief.metrics.registration.ray_tables`), so a pixel costs two
   reciprocals, a few multiply-adds and floor/ceil;
2. the splat: each footprint row is one 64-bit load, a packed min of four uint16 lanes and
   one store (:func:`_min4`; lanes past the footprint hold "nothing", a no-op), up to three
   rows (a D435's footprint spans at most 3 colour pixels per axis: 613/390 = 1.57), in an
   order where consecutive footprints do not overlap; wider footprints, and those whose
   four lanes would leave the z-buffer, by the general loop (the first loop marks them).
   The z-buffer becomes the result.

The z-buffer holds depth units minus one in uint16 (65535 = nothing): rounding and
clipping are monotone, so the minimum of rounded values is the rounded minimum the NumPy
reference computes, and ``+ 1`` with uint16 wrap-around turns "nothing" into 0.
The arithmetic follows the reference operation for operation, in float32 both;
tests/metrics/test_metrics_registration.py holds the two paths equal.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

_NONE = np.uint16(0xFFFF)  # z-buffer: no surface yet (units - 1 never reaches it)
_WIDE = 64  # added to a footprint's rows - 1 when the 4x3 lanes of the splat do not hold it
_F0, _F1, _HALF = np.float32(0.0), np.float32(1.0), np.float32(0.5)
_BROADCAST = np.uint64(0x0001_0001_0001_0001)  # a uint16 into all four lanes of a uint64
# lanes past a footprint's last column (columns - 1 = 0, 1, 2, 3) hold "nothing"
_PAST = np.array(
    [0xFFFF_FFFF_FFFF_0000, 0xFFFF_FFFF_0000_0000, 0xFFFF_0000_0000_0000, 0], np.uint64
)


# error_model="numpy": no zero-division checks in the loops (inputs are validated before)
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _store(u, x0, y0, x1, y1, ok, value, w, h, max_footprint, bases, sxs, sys_, qs):
    """Cut pixel u's footprint to the image and store it with its z in units - 1."""
    # the outer bounds only keep the int32 conversion in range and change no decision (a
    # cut footprint is empty exactly when it was before)
    wf, hf = np.float32(w), np.float32(h)
    x0, y0 = min(max(x0, _F0), wf), min(max(y0, _F0), hf)
    x1, y1 = max(min(x1, wf - _F1), -_F1), max(min(y1, hf - _F1), -_F1)
    sx, sy = x1 - x0, y1 - y0
    mf = np.float32(max_footprint)
    ok = ok & (sx >= _F0) & (sy >= _F0) & (sx < mf) & (sy < mf)
    # four lanes hold the footprint's columns (the last inside the z-buffer), three rows
    fits = (sx <= np.float32(3)) & (sy <= np.float32(2))
    fits = fits & ((x0 + np.float32(3) < wf) | (y1 + _F1 < hf))
    q = np.rint(value) if ok else _F1
    q = min(max(q, _F1), np.float32(65535.0)) - _F1
    bases[u] = np.int32(y0) * np.int32(w) + np.int32(x0)
    # through int32: a dropped pixel's spans may be out of int8's range (its -1 says enough)
    sxs[u] = np.int8(np.int32(sx) if ok else -1)
    sys_[u] = np.int8((np.int32(sy) if ok else 0) + (0 if fits else _WIDE))
    qs[u] = np.uint16(q)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _boxes(raw_row, col, lo, hi, t, k, w, h, z_colour, max_footprint, bases, sxs, sys_, qs):
    """Each pixel of a depth row -> the colour pixels its footprint overlaps, and its z.

    raw_row (W_d,) depth units; col (3, W_d + 1) float32 corner-column table; lo, hi (3,)
    this row's upper and lower corner-row terms; t (3,) the translation in the tables'
    units; k (4,) what turns a corner's x/z, y/z into the first and last colour pixel it
    reaches (cx + 1/2 + eps, cx - 1/2 - eps, the same for y). Out, per pixel: index of the
    footprint's first colour pixel (int32), columns - 1 (int8, -1: nothing to splat), rows
    - 1 (int8, + _WIDE when the splat's fixed 4x3 block does not hold it), z in units - 1
    (uint16).
    """
    for u in range(raw_row.shape[0]):
        raw = raw_row[u]
        z = np.float32(raw)
        a0 = (col[0, u] + lo[0]) * z + t[0]
        a1 = (col[1, u] + lo[1]) * z + t[1]
        a2 = (col[2, u] + lo[2]) * z + t[2]
        b0 = (col[0, u + 1] + hi[0]) * z + t[0]
        b1 = (col[1, u + 1] + hi[1]) * z + t[1]
        b2 = (col[2, u + 1] + hi[2]) * z + t[2]
        ok = (raw > 0) & (a2 > _F0) & (b2 > _F0)
        inv_a = _F1 / (a2 if ok else _F1)  # a harmless divisor where the pixel is dropped
        inv_b = _F1 / (b2 if ok else _F1)
        ua, va = a0 * inv_a, a1 * inv_a
        ub, vb = b0 * inv_b, b1 * inv_b
        x0 = np.floor(min(ua, ub) + k[0])
        x1 = np.ceil(max(ua, ub) + k[1])
        y0 = np.floor(min(va, vb) + k[2])
        y1 = np.ceil(max(va, vb) + k[3])
        value = (a2 + b2) * _HALF if z_colour else z
        _store(u, x0, y0, x1, y1, ok, value, w, h, max_footprint, bases, sxs, sys_, qs)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _centres(raw_row, col, c, t, k, w, h, z_colour, max_footprint, bases, sxs, sys_, qs):
    """As :func:`_boxes`, each pixel's centre alone (``fill_splat_gaps=False``): col
    (3, W_d) the centre-column table, c (3,) this row's term, k (2,) cx + 1/2, cy + 1/2."""
    for u in range(raw_row.shape[0]):
        raw = raw_row[u]
        z = np.float32(raw)
        c0 = (col[0, u] + c[0]) * z + t[0]
        c1 = (col[1, u] + c[1]) * z + t[1]
        c2 = (col[2, u] + c[2]) * z + t[2]
        ok = (raw > 0) & (c2 > _F0)
        inv = _F1 / (c2 if ok else _F1)
        x0 = np.floor(c0 * inv + k[0])
        y0 = np.floor(c1 * inv + k[1])
        value = c2 if z_colour else z
        _store(u, x0, y0, x0, y0, ok, value, w, h, max_footprint, bases, sxs, sys_, qs)


@intrinsic
def _min4(typingctx, zbuf, index, lanes):
    """``zbuf[index : index + 4] = min(zbuf[index : index + 4], lanes)`` (uint16 lanes of a
    uint64) as one 64-bit load, a packed min and one store: a third of the memory operations
    of three scalar min-stores, which set the splat's pace."""
    sig = types.void(zbuf, index, lanes)

    def codegen(context, builder, signature, args):
        buf, at, new = args
        ptr = builder.gep(context.make_array(signature.args[0])(context, builder, buf).data, [at])
        vec = ir.VectorType(ir.IntType(16), 4)
        ptr = builder.bitcast(ptr, vec.as_pointer())
        old, new = builder.load(ptr, align=2), builder.bitcast(new, vec)
        builder.store(builder.select(builder.icmp_unsigned("<", new, old), new, old), ptr, align=2)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _splat(zbuf, w, stride, bases, sxs, sys_, qs):
    """Min each pixel's z into the colour pixels of its footprint (zbuf (H_c * W_c,)).

    In the order 0, s, 2s, ..., 1, 1 + s, ...: footprints ``stride`` pixels apart do not
    overlap, so no 64-bit load waits for a partly overlapping store just made (a
    failed store-to-load forward costs more than the min itself)."""
    # unsigned indices: no negative-index wrap-around code in the loop (all are >= 0)
    ustride, step, stop = np.uint64(w), np.uint64(stride), np.uint64(bases.shape[0])
    for offset in range(stride):
        u = np.uint64(offset)
        while u < stop:
            sx = sxs[u]
            if sx >= 0:
                q, sy = qs[u], sys_[u]
                base = np.uint64(bases[u])
                if sy < _WIDE:
                    # the footprint's columns, then "nothing" (a no-op min) in each row
                    lanes = (np.uint64(q) * _BROADCAST) | _PAST[sx]
                    _min4(zbuf, base, lanes)
                    if sy >= 1:
                        _min4(zbuf, base + ustride, lanes)
                    if sy >= 2:
                        _min4(zbuf, base + ustride + ustride, lanes)
                else:
                    for dy in range(sy - _WIDE + 1):
                        row = base + np.uint64(dy) * ustride
                        for dx in range(sx + 1):
                            i = row + np.uint64(dx)
                            zbuf[i] = min(zbuf[i], q)
            u += step


@numba.njit(cache=True, nogil=True, error_model="numpy")
def register(
    depth: np.ndarray,  # (H_d, W_d) integer depth units
    col: np.ndarray,  # (3, W_d + 1) corner or (3, W_d) centre columns, float32
    row: np.ndarray,  # (H_d + 1, 3) corner or (H_d, 3) centre rows, float32
    t: np.ndarray,  # (3,) float32
    k: np.ndarray,  # (4,) corner or (2,) centre offsets, float32
    w: int,
    h: int,
    fill: bool,
    z_colour: bool,
    max_footprint: int,
    stride: int,  # splat order: footprints this many pixels apart do not overlap
) -> np.ndarray:
    """Registered depth, uint16 (H_c, W_c), 0 where no depth pixel lands."""
    hd, wd = depth.shape
    zbuf = np.full(h * w, _NONE, dtype=np.uint16)
    bases, qs = np.empty(wd, np.int32), np.empty(wd, np.uint16)
    sxs, sys_ = np.empty(wd, np.int8), np.empty(wd, np.int8)
    for v in range(hd):
        if fill:
            _boxes(depth[v], col, row[v], row[v + 1], t, k, w, h, z_colour, max_footprint,
                   bases, sxs, sys_, qs)  # fmt: skip
        else:
            _centres(depth[v], col, row[v], t, k, w, h, z_colour, max_footprint, bases,
                     sxs, sys_, qs)  # fmt: skip
        _splat(zbuf, w, stride, bases, sxs, sys_, qs)
    for i in range(h * w):
        zbuf[i] += np.uint16(1)  # 65535 (nothing) wraps to 0
    return zbuf.reshape(h, w)
