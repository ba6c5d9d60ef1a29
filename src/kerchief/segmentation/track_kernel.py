"""The compiled path of the classical tracker's per-frame pass (:mod:`.frame_pass`).

The reference is NumPy and OpenCV: the colour table looked up through a uint16 index
image, the depth band by ``cv2.inRange``, the leading edge by a whole-window Euclidean
distance transform, closing and opening by ``cv2.morphologyEx``, the regions by
``cv2.connectedComponentsWithStats``. Here, over the tracking window:

* :func:`candidate_words`: colour and band over the window of the frame, read in place,
  a row at a time in short loops that are vector code but the table read (table cells,
  band test in the depth's own lanes, skipped for 64 pixels without a cloth colour),
  written as bit-packed words (:mod:`kerchief.segmentation.bitmorph`'s layout: the
  closing, opening and labelling work on them); the leading edge only at the pixels behind
  the band: a pixel is within L of a band pixel iff some row r + dy, |dy| <= L, has one
  within isqrt(L^2 - dy^2) columns (the exact Euclidean test the precise distance
  transform makes), read from the band's words;
* closing and opening on bit-packed rows (:mod:`kerchief.segmentation.bitmorph`);
* the regions, from the words' runs: :mod:`kerchief.segmentation.region_kernel`;
* the colour learning's class sums (:func:`learning_sums`: of packed masks and the whole
  frame, uint32 lanes) and sample, and the mixtures' grid distances.

tests/segmentation/test_track_kernel.py holds each equal to its reference, and the
tracker's masks equal bit for bit (twin frames, real cloth frames and photographs).
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


ALL_ONES = np.uint64(0xFFFFFFFFFFFFFFFF)  # a word of 64 set pixels


_PACK_BYTES = np.uint64(0x0102040810204080)  # 8 bytes of 0/1 -> their 8 bits (byte j, bit j)


@numba.njit(**_JIT)
def candidate_words(color, cy0, cx0, lut, depth, dy0, dx0, has_depth, float_depth, lo, hi,
                    behind, lead, w, words, lag, cells, row):  # fmt: skip
    """words (h, ceil(w / 64)) uint64, bit b of word i = window pixel (r, 64 i + b): the
    window of ``color`` at (row cy0, column cx0) (``depth``'s at (dy0, dx0)) cloth-coloured
    (``lut`` at cell r>>3, g>>3, b>>3) and inside the band [lo, hi] or without depth; with
    ``lead`` >= 1 also the cloth-coloured pixels behind the band (depth > ``behind``) within
    ``lead`` px of one inside. Bits past ``w`` are 0. ``lo``, ``hi`` and ``behind`` are of
    the depth's type (narrow lanes). Scratch: ``lag`` (h w) int64, ``cells`` (>= w) uint16,
    ``row`` (>= 192 ceil(w / 64)) bool. Returns the number of pixels set.

    A row at a time: the table cells from the colour and the band test are vector code,
    the table read the one scalar loop (a byte a pixel), and the row's bytes are packed
    into words 8 at a time (one multiply each)."""
    h, nw = words.shape
    nb = np.uint64(64 * nw)
    uw, u1, u2, u3 = np.uint64(w), np.uint64(1), np.uint64(2), np.uint64(3)
    inside, lagging, near = row[:nb], row[nb : 2 * nb], row[2 * nb : 3 * nb]
    for c in range(uw, nb):  # bits past the row's end stay 0
        inside[c] = lagging[c] = near[c] = False
    inside64, lagging64, near64 = (
        inside.view(np.uint64),
        lagging.view(np.uint64),
        near.view(np.uint64),
    )
    cf, df = color.reshape(-1), depth.reshape(-1)
    c_pitch, d_pitch = np.uint64(color.shape[1] * 3), np.uint64(depth.shape[1])
    looked_up = (near if has_depth else inside).view(np.uint8)
    table = lut.view(np.uint8)  # bytes: a load and a store a pixel, no compare
    n_sure, n_lag = 0, 0
    for r in range(h):
        # unsigned indices from the runtime offsets: no negative-index wrap-around code
        cb = np.uint64(cy0 + r) * c_pitch + np.uint64(3 * cx0)
        for c in range(uw):
            k = cb + u3 * c
            cells[c] = (((np.uint16(cf[k]) >> 3) << 10) | ((np.uint16(cf[k + u1]) >> 3) << 5)
                        | (np.uint16(cf[k + u2]) >> 3))  # fmt: skip
        for c in range(uw):
            looked_up[c] = table[cells[c]]
        if has_depth:
            db = np.uint64(dy0 + r) * d_pitch + np.uint64(dx0)
            for i in range(nw):  # a cloth-coloured pixel in 64 or the depth is not read
                if not _any_octet(near64, 8 * i):
                    for j in range(8 * i, 8 * i + 8):
                        inside64[j] = lagging64[j] = np.uint64(0)
                    continue
                for c in range(np.uint64(64 * i), min(uw, np.uint64(64 * i + 64))):
                    d, cloth = df[db + c], near[c]
                    ok = (not d > 0 if float_depth else d == 0) | ((lo <= d) & (d <= hi))
                    inside[c] = cloth & ok
                    lagging[c] = cloth & (~ok) & (d > behind)
        out = words[r]
        _pack(inside64, nw, out)
        for i in range(nw):
            n_sure += _popcount(out[i])
        if has_depth and lead >= 1:  # behind the band: kept only near it, found after
            for i in range(nw):
                if _any_octet(lagging64, 8 * i):
                    late = _word(lagging64, i)
                    while late:
                        lag[n_lag] = r * w + 64 * i + trailing_zeros(late)
                        n_lag += 1
                        late &= late - np.uint64(1)
    if n_lag == 0 or lead < 1 or n_sure == 0:
        return n_sure
    spans = np.empty(lead + 1, np.int64)
    for dy in range(lead + 1):  # isqrt(lead^2 - dy^2), exactly
        left, s = lead * lead - dy * dy, np.int64(np.sqrt(np.float64(lead * lead - dy * dy)))
        while s * s > left:
            s -= 1
        while (s + 1) * (s + 1) <= left:
            s += 1
        spans[dy] = s
    kept = 0
    for i in range(n_lag):  # against the band's pixels only: the kept ones are set after
        r, c = lag[i] // w, lag[i] % w
        for dy in range(-min(lead, r), min(lead, h - 1 - r) + 1):
            s = spans[abs(dy)]
            if _any_bit(words[r + dy], max(0, c - s), min(w - 1, c + s)):
                lag[kept] = lag[i]
                kept += 1
                break
    for i in range(kept):
        r, c = lag[i] // w, lag[i] % w
        words[r, c >> 6] |= np.uint64(1) << np.uint64(c & 63)
    return n_sure + kept


@numba.njit(**_JIT, inline="always")
def _any_bit(row, a, b):
    """Whether any bit of columns a..b (inclusive) of a packed row is set."""
    ia, ib = a >> 6, b >> 6
    lo_mask = ALL_ONES << np.uint64(a & 63)
    hi_mask = ALL_ONES >> np.uint64(63 - (b & 63))
    if ia == ib:
        return (row[ia] & lo_mask & hi_mask) != 0
    if row[ia] & lo_mask or row[ib] & hi_mask:
        return True
    for i in range(ia + 1, ib):  # noqa: SIM110 (no generators in compiled code)
        if row[i]:
            return True
    return False


@numba.njit(**_JIT, inline="always")
def _word(octets, i):
    """The 64 bytes 0/1 ``octets[8 i : 8 i + 8]`` (uint64 each) as the bits of a word."""
    word = np.uint64(0)
    for j in range(8):
        word |= ((octets[8 * i + j] * _PACK_BYTES) >> np.uint64(56)) << np.uint64(8 * j)
    return word


@numba.njit(**_JIT, inline="always")
def _pack(octets, nw, out):
    """out[i] = :func:`_word` (octets, i) for each of the row's ``nw`` words."""
    for i in range(nw):
        out[i] = _word(octets, i)


@numba.njit(**_JIT, inline="always")
def trailing_zeros(v):
    """Trailing zero bits of a nonzero uint64 (the popcount of the bits below its lowest
    set bit)."""
    return _popcount((v & (~v + np.uint64(1))) - np.uint64(1))


@numba.njit(**_JIT, inline="always")
def _any_octet(octets, k):
    """Whether any of the 64 bytes ``octets[k : k + 8]`` (uint64 each) is nonzero."""
    return (octets[k] | octets[k + 1] | octets[k + 2] | octets[k + 3] | octets[k + 4]
            | octets[k + 5] | octets[k + 6] | octets[k + 7]) != 0  # fmt: skip


@numba.njit(**_JIT, inline="always")
def _popcount(v):
    """Set bits of a uint64 (SWAR)."""
    v = v - ((v >> np.uint64(1)) & np.uint64(0x5555555555555555))
    v = (v & np.uint64(0x3333333333333333)) + ((v >> np.uint64(2)) & np.uint64(0x3333333333333333))
    v = (v + (v >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return np.int64((v * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(**_JIT)
def mahalanobis(x, mean, inv):
    """(x_i - mean)^T inv (x_i - mean) for each row of x (n, 3) float64: the sum in the
    order ``np.einsum("ij,jk,ik->i", d, inv, d)`` makes it, so the same numbers (test),
    ~15x faster on the 32^3 colour grid."""
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        acc = 0.0
        for j in range(3):
            dj = x[i, j] - mean[j]
            for k in range(3):
                acc += dj * inv[j, k] * (x[i, k] - mean[k])
        out[i] = acc
    return out


@numba.njit(**_JIT)
def linear_table(r, g, b, threshold, out):
    """out[(i n + j) n + k] = (r[i] + g[j]) + b[k] > threshold (n = r.size): the sum in the
    order NumPy's ``r[:, None, None] + g[None, :, None] + b[None, None, :]`` makes it, so
    the same table (test), without its two 32^3 float temporaries."""
    n = r.size
    for i in range(n):
        for j in range(n):
            rg, base = r[i] + g[j], (i * n + j) * n
            for k in range(n):
                out[base + k] = rg + b[k] > threshold


CLASS_SUMS_MAX_WIDTH = 32768  # int32 sums of a row this wide cannot overflow (255^2 a pixel)


@numba.njit(**_JIT)
def class_sums(red, green, blue, where, out):
    """out (10,) int64 += the count of ``where``'s pixels (uint8 0/1) and the sums of
    their r, g, b and rr, rg, rb, gg, gb, bb (``red``, ``green``, ``blue``: the colour's
    planes, at most CLASS_SUMS_MAX_WIDTH wide). Integers, so exact in any order; a row's
    in int32, branch-free, which LLVM packs into vector code."""
    h, w = where.shape
    for r in range(h):
        m_row, r_row, g_row, b_row = where[r], red[r], green[r], blue[r]
        n = x1 = y1 = z1 = xx = xy = xz = yy = yz = zz = np.int32(0)
        for c in range(w):
            m = np.int32(m_row[c])
            x, y, z = np.int32(r_row[c]) * m, np.int32(g_row[c]) * m, np.int32(b_row[c]) * m
            n, x1, y1, z1 = n + m, x1 + x, y1 + y, z1 + z
            xx, xy, xz = xx + x * x, xy + x * y, xz + x * z
            yy, yz, zz = yy + y * y, yz + y * z, zz + z * z
        out[0] += n
        out[1] += x1
        out[2] += y1
        out[3] += z1
        out[4] += xx
        out[5] += xy
        out[6] += xz
        out[7] += yy
        out[8] += yz
        out[9] += zz


@numba.njit(**_JIT, inline="always")
def _add_row(out, k, n, x1, y1, z1, xx, xy, xz, yy, yz, zz):
    out[k, 0] += n
    out[k, 1] += x1
    out[k, 2] += y1
    out[k, 3] += z1
    out[k, 4] += xx
    out[k, 5] += xy
    out[k, 6] += xz
    out[k, 7] += yy
    out[k, 8] += yz
    out[k, 9] += zz


@numba.njit(**_JIT)
def learning_sums(color, y0, x0, cloth, near, w, out):
    """out (3, 10) int64 += :func:`class_sums`' count and sums of the pixels of the packed
    ``cloth`` (row 0) and ``near`` (row 1) masks (h, ceil(w / 64)) uint64, a window at
    (y0, x0) of the frame ``color`` (H, W, 3), W <= CLASS_SUMS_MAX_WIDTH, and of all the
    frame's pixels (row 2): the background outside ``near`` is row 2 less row 1, exactly.
    A row's sums in uint32 (they cannot reach 2^32 at that width; NumPy's int64 lanes
    would be 8 a vector, 11x slower); words without a bit of ``near`` are skipped
    (``cloth`` lies inside it)."""
    hf, wf = color.shape[0], color.shape[1]
    cf = color.reshape(-1)
    u1, u2, u3 = np.uint64(1), np.uint64(2), np.uint64(3)
    for r in range(hf):  # the whole frame: no mask
        b = np.uint64(r * wf * 3)
        x1 = y1 = z1 = xx = xy = xz = yy = yz = zz = np.uint32(0)
        for c in range(np.uint64(wf)):
            k = b + u3 * c
            x, y, z = np.uint32(cf[k]), np.uint32(cf[k + u1]), np.uint32(cf[k + u2])
            x1, y1, z1 = np.uint32(x1 + x), np.uint32(y1 + y), np.uint32(z1 + z)
            xx, xy, xz = np.uint32(xx + x * x), np.uint32(xy + x * y), np.uint32(xz + x * z)
            yy, yz, zz = np.uint32(yy + y * y), np.uint32(yz + y * z), np.uint32(zz + z * z)
        _add_row(out, 2, wf, x1, y1, z1, xx, xy, xz, yy, yz, zz)
    h, nw = near.shape
    for r in range(h):
        b = np.uint64((y0 + r) * wf * 3)
        for i in range(nw):
            if near[r, i]:
                c0 = b + u3 * np.uint64(x0 + 64 * i)
                n_px = min(64, w - 64 * i)
                _masked_sums(cf, c0, n_px, near[r, i], out, 1)
                if cloth[r, i]:
                    _masked_sums(cf, c0, n_px, cloth[r, i], out, 0)


@numba.njit(**_JIT, inline="always")
def _masked_sums(cf, c0, n_px, bits, out, k):
    """out[k] += the count and sums of the pixels j < n_px from byte c0 of the flat
    colour ``cf`` whose bit j of ``bits`` is set (uint32, as :func:`learning_sums`)."""
    u1, u2, u3 = np.uint64(1), np.uint64(2), np.uint64(3)
    n = x1 = y1 = z1 = xx = xy = xz = yy = yz = zz = np.uint32(0)
    for j in range(np.uint64(n_px)):
        m = np.uint32((bits >> j) & u1)
        q = c0 + u3 * j
        x, y, z = np.uint32(cf[q]) * m, np.uint32(cf[q + u1]) * m, np.uint32(cf[q + u2]) * m
        n, x1, y1, z1 = np.uint32(n + m), np.uint32(x1 + x), np.uint32(y1 + y), np.uint32(z1 + z)
        xx, xy, xz = np.uint32(xx + x * x), np.uint32(xy + x * y), np.uint32(xz + x * z)
        yy, yz, zz = np.uint32(yy + y * y), np.uint32(yz + y * z), np.uint32(zz + z * z)
    _add_row(out, k, n, x1, y1, z1, xx, xy, xz, yy, yz, zz)


@numba.njit(**_JIT)
def gather_ranks(color, where, ranks, out):
    """out[i] (n, 3) = the colour of pixel number ``ranks[i]`` (ascending) among the set
    pixels of ``where`` in raster order: what ``color[where][ranks]`` gives, without the
    whole class gathered."""
    h, w = where.shape
    i, seen = 0, 0
    n = ranks.size
    for r in range(h):
        for c in range(w):
            if where[r, c]:
                while i < n and ranks[i] == seen:
                    out[i, 0], out[i, 1], out[i, 2] = color[r, c, 0], color[r, c, 1], color[r, c, 2]
                    i += 1
                if i == n:
                    return
                seen += 1
