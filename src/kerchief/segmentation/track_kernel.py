"""The compiled path of the classical tracker's per-frame pass (:mod:`.frame_pass`).

The reference is NumPy and OpenCV: the colour table looked up through a uint16 index
image, the depth band by ``cv2.inRange``, the leading edge by a whole-window Euclidean
distance transform, closing and opening by ``cv2.morphologyEx``, the regions by
``cv2.connectedComponentsWithStats``. Here, over the tracking window:

* :func:`candidates`: one pass for colour and band (table cell, band test, both in
  registers); the leading edge from per-row distances to the nearest band pixel, read
  only at the pixels behind the band (a pixel is within L of a band pixel iff some row
  r + dy, |dy| <= L, has one within isqrt(L^2 - dy^2) columns, the exact Euclidean test
  the precise distance transform makes, read from per-row prefix counts);
* closing and opening on bit-packed rows (:mod:`kerchief.segmentation.bitmorph`);
* :func:`label`: each row's runs, joined (union-find) with the runs of the row above
  they touch, then each region's statistics from its runs and its first 2x2 block, the
  order OpenCV's block-based labelling numbers regions in; :func:`paint` fills the kept
  regions' runs.

tests/segmentation/test_track_kernel.py holds each equal to its reference, and the
tracker's masks equal bit for bit (twin frames, real cloth frames and photographs).
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def candidates(color, lut, depth, has_depth, float_depth, lo, hi, behind, lead, out, prefix, lag):
    """out (h, w) uint8 = cloth-coloured (``lut`` at cell r>>3, g>>3, b>>3) and inside
    the band [lo, hi] or without depth; with ``lead`` >= 1 also the cloth-coloured pixels
    behind the band (depth > ``behind``) within ``lead`` px of one inside. Scratch:
    ``prefix`` (h, w + 1) int32, ``lag`` (h w) int64. Returns the number of pixels set."""
    h, w = out.shape
    n_sure, n_lag = 0, 0
    for r in range(h):
        row = out[r]
        for c in range(w):
            cell = ((np.int32(color[r, c, 0]) >> 3) << 10) | ((np.int32(color[r, c, 1]) >> 3) << 5)
            v = 0
            if lut[cell | (np.int32(color[r, c, 2]) >> 3)]:
                if has_depth:
                    d = depth[r, c]  # integer depth against integer limits: no conversion
                    if (not d > 0 if float_depth else d == 0) or (lo <= d <= hi):
                        v = 1
                    elif d > behind:
                        lag[n_lag] = r * w + c  # behind the band: kept only near it
                        n_lag += 1
                else:
                    v = 1
            row[c] = v
            n_sure += v
    if n_lag == 0 or lead < 1 or n_sure == 0:
        return n_sure
    for r in range(h):  # per-row prefix counts of the band's pixels
        row, pre = out[r], prefix[r]
        pre[0] = 0
        for c in range(w):
            pre[c + 1] = pre[c] + row[c]
    spans = np.empty(lead + 1, np.int64)
    for dy in range(lead + 1):  # isqrt(lead^2 - dy^2), exactly
        left, s = lead * lead - dy * dy, np.int64(np.sqrt(np.float64(lead * lead - dy * dy)))
        while s * s > left:
            s -= 1
        while (s + 1) * (s + 1) <= left:
            s += 1
        spans[dy] = s
    kept = 0
    for i in range(n_lag):
        r, c = lag[i] // w, lag[i] % w
        for dy in range(-min(lead, r), min(lead, h - 1 - r) + 1):
            s = spans[abs(dy)]
            pre = prefix[r + dy]
            if pre[min(w, c + s + 1)] > pre[max(0, c - s)]:
                out[r, c] = 1
                kept += 1
                break
    return n_sure + kept


@numba.njit(**_JIT)
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(**_JIT)
def _join(parent, a, b):
    """Merge the sets of a and b (the smaller root stays the root); returns the root."""
    a, b = _find(parent, a), _find(parent, b)
    if a < b:
        parent[b] = a
        return a
    parent[a] = b
    return b


@numba.njit(**_JIT)
def label(mask, prev, has_prev, runs, parent):
    """8-connected regions of ``mask`` (h, w) uint8, from its runs: runs (>= h (w // 2 + 1),
    4) int32 scratch gets (row, start, end, label) of each run, parent (as many + 1)
    int32. Returns (n runs, n regions, stats (n, 7) int64: area, left, top, right, bottom,
    sum x, sum y; first 2x2 block (n,) int64; overlap (n,) int64: pixels at even (row,
    col) also in ``prev``); regions numbered 1.. in raster order of their first pixel, the
    runs' labels final."""
    h, w = mask.shape
    nr, nxt = 0, 1
    parent[0] = 0
    prev_lo = prev_hi = 0
    for r in range(h):
        row = mask[r]
        cur_lo, j, c = nr, prev_lo, 0
        while c < w:
            while c < w and row[c] == 0:
                c += 1
            if c == w:
                break
            s = c
            while c < w and row[c] != 0:
                c += 1
            # runs of the row above that touch [s, c) with 8-connectivity: ps <= c, pe >= s
            while j < prev_hi and runs[j, 2] < s:
                j += 1
            lab, k = 0, j
            while k < prev_hi and runs[k, 1] <= c:
                lab = runs[k, 3] if lab == 0 else _join(parent, lab, runs[k, 3])
                k += 1
            if lab == 0:
                parent[nxt] = nxt
                lab = nxt
                nxt += 1
            runs[nr, 0], runs[nr, 1], runs[nr, 2], runs[nr, 3] = r, s, c, lab
            nr += 1
        prev_lo, prev_hi = cur_lo, nr
    final = np.zeros(nxt, np.int32)
    n = 0
    for i in range(1, nxt):  # roots are the smallest label of their set: raster order
        if parent[i] == i:
            n += 1
            final[i] = n
        else:
            final[i] = final[_find(parent, i)]
    stats = np.zeros((n, 7), np.int64)
    stats[:, 1], stats[:, 2] = w, h
    first = np.full(n, np.iinfo(np.int64).max, np.int64)
    overlap = np.zeros(n, np.int64)
    nbw = (w + 1) // 2
    for i in range(nr):
        r, s, e = runs[i, 0], runs[i, 1], runs[i, 2]
        lab = final[runs[i, 3]]
        runs[i, 3] = lab
        st = stats[lab - 1]
        st[0] += e - s
        st[1], st[2] = min(st[1], s), min(st[2], r)
        st[3], st[4] = max(st[3], e - 1), max(st[4], r)
        st[5] += (s + e - 1) * (e - s) // 2
        st[6] += r * (e - s)
        first[lab - 1] = min(first[lab - 1], (r // 2) * nbw + s // 2)
        if has_prev and r % 2 == 0:
            cnt = 0
            for c in range(s + (s & 1), e, 2):
                cnt += prev[r, c]
            overlap[lab - 1] += cnt
    return nr, n, stats, first, overlap


@numba.njit(**_JIT)
def paint(runs, nr, keep, out):
    """out[row, start:end] = True for each run whose label ``keep`` holds (out zeroed)."""
    for i in range(nr):
        if keep[runs[i, 3]]:
            r = runs[i, 0]
            for c in range(runs[i, 1], runs[i, 2]):
                out[r, c] = True


@numba.njit(**_JIT)
def median_depth(depth, mask, r0, r1, c0, c1, counts):
    """(n, lower and upper middle value) of the uint16 depths > 0 at the pixels of ``mask``
    in rows [r0, r1), columns [c0, c1), by counting: ``counts`` (65536,) int64 scratch."""
    counts[:] = 0
    n = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            d = depth[r, c]
            on = mask[r, c] & (d > 0)
            counts[d] += on
            n += on
    if n == 0:
        return 0, 0.0, 0.0
    lo_k, hi_k = (n - 1) // 2, n // 2  # 0-based ranks of the two middle values
    lo = hi = -1
    seen = 0
    for v in range(1, counts.size):
        seen += counts[v]
        if lo < 0 and seen > lo_k:
            lo = v
        if seen > hi_k:
            hi = v
            break
    return n, np.float64(lo), np.float64(hi)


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
