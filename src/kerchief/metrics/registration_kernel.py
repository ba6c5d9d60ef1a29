"""The compiled path of :func:`kerchief.metrics.registration.register_depth_to_color`.

Per depth row, two loops, over the row's window only: the pixels whose footprints can
reach the colour image at the row's depth range (:func:`_window`, a bound in closed form;
a D435's wider depth view puts ~60 % of its pixels outside, which the cut would drop):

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
def _boxes(raw_row, col, lo, hi, t, k, w, h, z_colour, max_footprint, bases, sxs, sys_, qs, a, b):
    """Each pixel of a depth row -> the colour pixels its footprint overlaps, and its z.

    raw_row (W_d,) depth units; col (3, W_d + 1) float32 corner-column table; lo, hi (3,)
    this row's upper and lower corner-row terms; t (3,) the translation in the tables'
    units; k (4,) what turns a corner's x/z, y/z into the first and last colour pixel it
    reaches (cx + 1/2 + eps, cx - 1/2 - eps, the same for y). Out, per pixel: index of the
    footprint's first colour pixel (int32), columns - 1 (int8, -1: nothing to splat), rows
    - 1 (int8, + _WIDE when the splat's fixed 4x3 block does not hold it), z in units - 1
    (uint16). Only pixels [a, b) (the rest are known to land outside the colour image).
    """
    # unsigned: the indices are known >= 0 (no negative-index wrap-around code, which
    # would keep the loop from packing)
    for u in range(np.uint64(a), np.uint64(b)):
        u1 = u + np.uint64(1)
        raw = raw_row[u]
        z = np.float32(raw)
        a0 = (col[0, u] + lo[0]) * z + t[0]
        a1 = (col[1, u] + lo[1]) * z + t[1]
        a2 = (col[2, u] + lo[2]) * z + t[2]
        b0 = (col[0, u1] + hi[0]) * z + t[0]
        b1 = (col[1, u1] + hi[1]) * z + t[1]
        b2 = (col[2, u1] + hi[2]) * z + t[2]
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


_MARGIN_PX = 4.0  # the window's slack for the float32 pass's rounding (~1e-4 px)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _window(raw_row, col, lo, hi, t, k, w, h):
    """The pixels [a, b) of a depth row whose footprints can reach the colour image; the
    others would be dropped by :func:`_store` (their footprint lies wholly left, right,
    above or below it), so leaving them out changes nothing. (0, 0) for a row without
    depth, the whole row when the bound below does not apply.

    A corner's colour x (and y) is a ratio of two functions affine in its column u (the
    tables are affine in u) and affine in the depth z: monotone in u for each z and in z
    for each u, so over the row's corners and its depth range [zmin, zmax] the extremes
    lie at u = 0, W and z = zmin, zmax, and where x crosses a line is monotone in z too.
    In float64 from the tables, with ``_MARGIN_PX`` of slack."""
    wd = raw_row.shape[0]
    lo_raw, hi_raw = np.int64(65535), np.int64(0)
    for u in range(wd):  # the row's depth range, integer (a packed min/max); lower bound
        r = np.int64(raw_row[u])  # 65535 (or less) will do: the range must hold, not be tight
        lo_raw = min(lo_raw, r if r > 0 else np.int64(65535))
        hi_raw = max(hi_raw, r)
    if hi_raw <= 0:
        return 0, 0
    zmin, zmax = np.float64(min(lo_raw, hi_raw)), np.float64(hi_raw)
    m = _MARGIN_PX
    # x (as ua, from cx) at or below lx: the pixel's columns end before column 0; at or
    # above rx: they start past column w - 1 (what _store's cut then drops); y likewise
    lx, rx = -1.0 - np.float64(k[1]) - m, np.float64(w) - np.float64(k[0]) + m
    ly, ry = -1.0 - np.float64(k[3]) - m, np.float64(h) - np.float64(k[2]) + m
    c0, c2, c1 = np.float64(col[0, 0]), np.float64(col[2, 0]), np.float64(col[1, 0])
    d0 = (np.float64(col[0, wd]) - c0) / wd  # the tables' slopes per column
    d1 = (np.float64(col[1, wd]) - c1) / wd
    d2 = (np.float64(col[2, wd]) - c2) / wd
    t0, t1, t2 = np.float64(t[0]), np.float64(t[1]), np.float64(t[2])
    a, b = 0, wd
    y_below, y_above = True, True
    for corner in range(2):
        term = lo if corner == 0 else hi  # the pixel's upper-left corner, its lower-right
        p0, p1, p2 = c0 + np.float64(term[0]), c1 + np.float64(term[1]), c2 + np.float64(term[2])
        for zi in range(2):
            z = zmin if zi == 0 else zmax
            den0, den1 = p2 * z + t2, (p2 + d2 * wd) * z + t2  # the colour z at u = 0, W
            if not (den0 > 0 and den1 > 0):
                return 0, wd  # a corner behind the colour camera: no bound
            num0 = p0 * z + t0
            if not (d0 * den0 - d2 * num0 > 0):
                return 0, wd  # x not increasing in u
            sx_l, sx_r = z * (d0 - lx * d2), z * (d0 - rx * d2)
            if not (sx_l > 0 and sx_r > 0):
                return 0, wd
            # the corner column where x crosses lx, rx (x increasing: left of it, below);
            # the left corner is column u, the right one u + 1; one pixel of slack more
            ux_l, ux_r = (lx * den0 - num0) / sx_l, (rx * den0 - num0) / sx_r
            if not (abs(ux_l) < 1e6 and abs(ux_r) < 1e6):
                return 0, wd  # (NaN included)
            left = int(np.floor(ux_l)) - corner - 1  # pixels before it: wholly left
            right = int(np.ceil(ux_r)) - corner + 1  # pixels from it on: wholly right
            if corner == 0 and zi == 0:
                a, b = left, right
            else:
                a, b = min(a, left), max(b, right)
            ny0, ny1 = p1 * z + t1, (p1 + d1 * wd) * z + t1
            for y in (ny0 / den0, ny1 / den1):
                y_below = y_below and y <= ly
                y_above = y_above and y >= ry
    if y_below or y_above:
        return 0, 0
    return min(max(a, 0), wd), min(max(b, 0), wd)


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
        a, b = 0, wd
        if fill:
            a, b = _window(depth[v], col, row[v], row[v + 1], t, k, w, h)
            _boxes(depth[v], col, row[v], row[v + 1], t, k, w, h, z_colour, max_footprint,
                   bases, sxs, sys_, qs, a, b)  # fmt: skip
        else:
            _centres(depth[v], col, row[v], t, k, w, h, z_colour, max_footprint, bases,
                     sxs, sys_, qs)  # fmt: skip
        _splat(zbuf, w, stride, bases[a:b], sxs[a:b], sys_[a:b], qs[a:b])
    for i in range(h * w):
        zbuf[i] += np.uint16(1)  # 65535 (nothing) wraps to 0
    return zbuf.reshape(h, w)
