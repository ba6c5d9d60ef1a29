"""The compiled path of the classical tracker's per-frame pass (:mod:`.frame_pass`).

The reference is NumPy and OpenCV: the colour table looked up through a uint16 index
image, the depth band by ``cv2.inRange``, the leading edge by a whole-window Euclidean
distance transform, closing and opening by ``cv2.morphologyEx``, the regions by
``cv2.connectedComponentsWithStats``. Here, over the tracking window:

* :func:`candidate_words`: one pass for colour and band over the window of the frame, read
  in place (table cell, band test, both in registers), written as bit-packed words
  (:mod:`kerchief.segmentation.bitmorph`'s layout: the closing, opening and labelling
  work on them, no byte image in between); the leading edge only at the pixels behind
  the band: a pixel is within L of a band pixel iff some row r + dy, |dy| <= L, has one
  within isqrt(L^2 - dy^2) columns (the exact Euclidean test the precise distance
  transform makes), read from the band's words;
* closing and opening on bit-packed rows (:mod:`kerchief.segmentation.bitmorph`);
* the regions, from the words' runs: :mod:`kerchief.segmentation.region_kernel`;
* the colour learning's class sums and sample, and the mixtures' grid distances.

tests/segmentation/test_track_kernel.py holds each equal to its reference, and the
tracker's masks equal bit for bit (twin frames, real cloth frames and photographs).
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


ALL_ONES = np.uint64(0xFFFFFFFFFFFFFFFF)  # a word of 64 set pixels


@numba.njit(**_JIT)
def candidate_words(color, cy0, cx0, lut, depth, dy0, dx0, has_depth, float_depth, lo, hi,
                    behind, lead, w, words, lag):  # fmt: skip
    """words (h, ceil(w / 64)) uint64, bit b of word i = window pixel (r, 64 i + b): the
    window of ``color`` at (row cy0, column cx0) (``depth``'s at (dy0, dx0)) cloth-coloured
    (``lut`` at cell r>>3, g>>3, b>>3) and inside the band [lo, hi] or without depth; with
    ``lead`` >= 1 also the cloth-coloured pixels behind the band (depth > ``behind``) within
    ``lead`` px of one inside. Bits past ``w`` are 0. Scratch: ``lag`` (h w) int64. Returns
    the number of pixels set."""
    h, nw = words.shape
    n_sure, n_lag = 0, np.uint64(0)
    # unsigned indices from the runtime offsets: no negative-index wrap-around code
    ux0, udx0, uw, u64 = np.uint64(cx0), np.uint64(dx0), np.uint64(w), np.uint64(64)
    for r in range(h):
        crow = color[np.uint64(cy0 + r)]
        drow = depth[np.uint64(dy0 + r)] if has_depth else depth[0]
        urw = np.uint64(r * w)
        for i in range(nw):
            word = np.uint64(0)
            c0 = np.uint64(64 * i)
            for c in range(c0, min(uw, c0 + u64)):
                px = ux0 + c
                cell = ((np.int32(crow[px, 0]) >> 3) << 10) | ((np.int32(crow[px, 1]) >> 3) << 5)
                v = 0
                if lut[np.uint32(cell | (np.int32(crow[px, 2]) >> 3))]:
                    if has_depth:
                        d = drow[udx0 + c]  # integer depth against integer limits
                        if (not d > 0 if float_depth else d == 0) or (lo <= d <= hi):
                            v = 1
                        elif d > behind:
                            lag[n_lag] = urw + c  # behind the band: kept only near it
                            n_lag += np.uint64(1)
                    else:
                        v = 1
                word |= np.uint64(v) << (c - c0)
                n_sure += v
            words[r, i] = word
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
