"""The compiled regions of the classical tracker's per-frame pass (:mod:`.frame_pass`).

The reference is ``cv2.connectedComponentsWithStats``, :func:`kerchief.segmentation.
region_choice.choose` and ``np.median``. Here: :func:`label`, each row's runs read from the
bit-packed mask's words (:mod:`kerchief.segmentation.bitmorph`'s layout), joined
(union-find) with the runs of the row above they touch, then each region's statistics
from its runs and its first 2x2 block, the order OpenCV's block-based labelling numbers
regions in; :func:`choose_paint` the regions kept and their centroid and reach, the same
numbers, the kept runs painted into the frame's mask and their depths counted for the
cloth's median depth as they are painted (:func:`paint_depth`) and the pixels on the
frame's edge counted (:func:`edge_pixels`, for the track's border test).
:func:`window_pass` runs the tracker's whole pass over its window in one call (the
candidates, the closing and opening, the regions), no Python between the steps.

tests/segmentation/test_track_kernel.py holds each equal to its reference, and the
tracker's masks equal bit for bit (twin frames, real cloth frames and photographs).
"""

from __future__ import annotations

import numba
import numpy as np

from kerchief.metrics.kernel_common import counted_middle
from kerchief.segmentation import bitmorph
from kerchief.segmentation import track_kernel as tk
from kerchief.segmentation.track_kernel import ALL_ONES
from kerchief.segmentation.track_kernel import trailing_zeros as _trailing_zeros

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT, inline="always")
def _next_bit(row, c, w, value):
    """The first column >= c of a packed row whose bit is ``value`` (w if none)."""
    nw = row.size
    i = c >> 6
    if i >= nw:
        return w
    flip = np.uint64(0) if value else ALL_ONES
    v = (row[i] ^ flip) & (ALL_ONES << np.uint64(c & 63))
    while v == 0:
        i += 1
        if i == nw:
            return w
        v = row[i] ^ flip
    return min(w, 64 * i + _trailing_zeros(v))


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
def label(words, w, prev, py0, px0, has_prev, runs, parent):
    """8-connected regions of the packed 0/1 image ``words`` (h, ceil(w / 64)) uint64 (bits
    past ``w`` ignored), from its runs: runs (>= h (w // 2 + 1),
    4) int32 scratch gets (row, start, end, label) of each run, parent (as many + 1)
    int32. Returns (n runs, n regions, stats (n, 7) int64: area, left, top, right, bottom,
    sum x, sum y; first 2x2 block (n,) int64; overlap (n,) int64: pixels at even (row,
    col) also in ``prev``, whose window is at row py0, column px0); regions numbered 1.. in raster order of their first pixel, the
    runs' labels final."""
    h = words.shape[0]
    nr, nxt = 0, 1
    parent[0] = 0
    prev_lo = prev_hi = 0
    for r in range(h):
        row = words[r]
        cur_lo, j, c = nr, prev_lo, 0
        while c < w:
            s = _next_bit(row, c, w, True)
            if s == w:
                break
            c = _next_bit(row, s, w, False)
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
            cnt, prow = 0, prev[py0 + r]
            for c in range(s + (s & 1), e, 2):
                cnt += prow[px0 + c]
            overlap[lab - 1] += cnt
    return nr, n, stats, first, overlap


MANY_KEPT = 3  # NumPy sums 3 or more rows in another order: the caller sums them itself


@numba.njit(**_JIT)
def choose_paint(runs, nr, stats, first, overlap, has_prev, shape, seeds, ox, oy,
                 min_region_px, out, depth, has_depth, counts, frame_h, frame_w):  # fmt: skip
    """:func:`~kerchief.segmentation.region_choice.choose` and :func:`paint` (or
    :func:`paint_depth`) of :func:`label`'s regions in one call, the same numbers: the
    regions ordered by their first 2x2 block (OpenCV's numbering), ``shape`` (cx, cy,
    reach) the previous mask's (used with ``has_prev``), ``seeds`` (k, 2) window x, y,
    (ox, oy) the window's place in the frame. Returns (status, kept area, y0, y1, x0, x1,
    cx, cy, reach, depth count, lower and upper middle depth, the painted pixels on the
    edge of a frame_h x frame_w frame (:func:`edge_pixels`; 0 for frame_h < 0)): status 0
    nothing kept, 1 painted, 2 at least MANY_KEPT regions kept: nothing painted, the
    caller decides."""
    n = stats.shape[0]
    order = np.argsort(first, kind="mergesort")  # stable
    rank = np.zeros(n + 1, np.int64)
    for i in range(n):
        rank[1 + order[i]] = i + 1
    keep = np.zeros(n + 1, np.bool_)  # by rank (OpenCV's label)
    cxs, cys = np.empty(n), np.empty(n)
    for i in range(n):
        st = stats[order[i]]
        cxs[i] = st[5] / st[0] + ox
        cys[i] = st[6] / st[0] + oy
    if has_prev:
        cx, cy, reach = shape[0], shape[1], shape[2]
        best, best_i = 0, -1
        for i in range(n):
            st = stats[order[i]]
            ov = overlap[order[i]]
            near = np.hypot(cxs[i] - cx, cys[i] - cy) <= 1.25 * reach + 10.0
            keep[i + 1] = st[0] >= min_region_px and (ov > 0 or near)
            if ov > best:
                best, best_i = ov, i
        if best_i >= 0:
            keep[best_i + 1] = True
    if not keep.any():
        for j in range(seeds.shape[0]):
            x, y = seeds[j, 0], seeds[j, 1]
            for i in range(nr):
                if runs[i, 0] == y and runs[i, 1] <= x < runs[i, 2]:
                    keep[rank[runs[i, 3]]] = True
                    break
    if not keep.any():
        big_i, big_a = 0, -1
        for i in range(n):
            a = stats[order[i], 0]
            if a > big_a:
                big_i, big_a = i, a
        if big_a >= min_region_px:
            keep[big_i + 1] = True
    m = 0
    for i in range(1, n + 1):
        m += keep[i]
    if m == 0:
        return 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0
    if m >= MANY_KEPT:
        return 2, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0
    area, wsum, sx, sy = 0, 0.0, 0.0, 0.0
    y0, x0, y1, x1 = 1 << 62, 1 << 62, -(1 << 62), -(1 << 62)
    for i in range(n):  # in label order, as NumPy sums a few rows
        if keep[i + 1]:
            st = stats[order[i]]
            wi = np.float64(st[0])
            sx += cxs[i] * wi
            sy += cys[i] * wi
            wsum += wi
            area += st[0]
            y0, x0 = min(y0, st[2] + oy), min(x0, st[1] + ox)
            y1, x1 = max(y1, st[4] + 1 + oy), max(x1, st[3] + 1 + ox)
    c0, c1 = sx / wsum, sy / wsum
    mx, my = 0.0, 0.0
    for i in range(n):
        if keep[i + 1]:
            st = stats[order[i]]
            for xx in (st[1] + ox, st[3] + 1 + ox):
                d = xx - c0
                mx = max(mx, d * d)
            for yy in (st[2] + oy, st[4] + 1 + oy):
                d = yy - c1
                my = max(my, d * d)
    reach_out = np.sqrt(mx + my)
    byrun = np.zeros(n + 1, np.bool_)  # keep by the runs' labels
    for lab in range(1, n + 1):
        byrun[lab] = keep[rank[lab]]
    k, lo, hi = 0, 0.0, 0.0
    if has_depth:
        k, lo, hi = paint_depth(runs, nr, byrun, out, depth, oy, ox, counts)
    else:
        paint(runs, nr, byrun, out)
    edge = edge_pixels(runs, nr, byrun, oy, ox, frame_h, frame_w) if frame_h >= 0 else 0
    return 1, area, y0, y1, x0, x1, c0, c1, reach_out, k, lo, hi, edge


@numba.njit(**_JIT)
def paint(runs, nr, keep, out):
    """out[row, start:end] = True for each run whose label ``keep`` holds (out zeroed)."""
    for i in range(nr):
        if keep[runs[i, 3]]:
            o_row = out[runs[i, 0]]
            for c in range(np.uint64(runs[i, 1]), np.uint64(runs[i, 2])):  # no wrap-around
                o_row[c] = True


@numba.njit(**_JIT)
def paint_depth(runs, nr, keep, out, depth, r0, c0, counts):
    """:func:`paint`, and (n, lower and upper middle value) of the uint16 depths > 0 of
    the painted pixels, the window's run (row, column) at depth[r0 + row, c0 + column]
    (what :func:`median_depth` gives of the painted mask, without another pass).
    ``counts`` (4, 65536) int64 zero, left zero: four histograms in turn, so neighbours
    of equal depth do not wait on each other's increment."""
    n, lo_d, hi_d = 0, 65535, 1
    uc0, three = np.uint64(c0), np.uint64(3)  # unsigned: no wrap-around code per pixel
    for i in range(nr):
        if keep[runs[i, 3]]:
            r = runs[i, 0]
            o_row, d_row = out[r], depth[r0 + r]
            for c in range(np.uint64(runs[i, 1]), np.uint64(runs[i, 2])):
                o_row[c] = True
                du = np.uint64(d_row[uc0 + c])
                counts[c & three, du] += 1
                d = np.int64(du)
                if d > 0:
                    lo_d, hi_d = min(lo_d, d), max(hi_d, d)
    for q in range(1, 4):
        for v in range(lo_d, hi_d + 1):
            counts[0, v] += counts[q, v]
            counts[q, v] = 0
        counts[q, 0] = 0
    for v in range(lo_d, hi_d + 1):
        n += counts[0, v]
    if n == 0:
        lo_d = hi_d = 1
    return counted_middle(counts[0], n, lo_d, hi_d)


@numba.njit(**_JIT)
def median_depth(depth, mask, r0, r1, c0, c1, counts):
    """(n, lower and upper middle value) of the uint16 depths > 0 at the pixels of ``mask``
    in rows [r0, r1), columns [c0, c1), by counting: ``counts`` (65536,) int64 scratch,
    zero on entry and left zero (only the bins between the least and the largest depth
    counted are touched)."""
    n, lo_d, hi_d = 0, 65536, 0
    cur, k = 0, 0  # a run of equal depths is counted at once: neighbours share a depth
    for r in range(r0, r1):
        m_row, d_row = mask[r], depth[r]
        for c in range(np.uint64(c0), np.uint64(c1)):  # unsigned: no wrap-around code
            if m_row[c]:
                d = np.int64(d_row[c])
                if d > 0:
                    if d != cur:
                        counts[cur] += k
                        cur, k = d, 0
                        lo_d, hi_d = min(lo_d, d), max(hi_d, d)
                    k += 1
                    n += 1
    counts[cur] += k
    return counted_middle(counts, n, lo_d, hi_d)


@numba.njit(**_JIT)
def edge_pixels(runs, nr, keep, oy, ox, frame_h, frame_w):
    """Pixels of the runs whose label ``keep`` holds (window at row oy, column ox of a
    frame_h x frame_w frame) on the frame's edge, counted as
    :func:`~kerchief.segmentation.track.edge_touch` counts them (its first and last row,
    then its first and last column between them)."""
    n = 0
    for i in range(nr):
        if keep[runs[i, 3]]:
            r, s, e = runs[i, 0] + oy, runs[i, 1] + ox, runs[i, 2] + ox
            n += (e - s) * ((r == 0) + (r == frame_h - 1))
            if 0 < r < frame_h - 1:
                n += (s == 0) + (e == frame_w)
    return n


@numba.njit(**_JIT)
def window_pass(color, y0, x0, lut, depth, dy0, dx0, has_depth, float_depth, lo, hi, behind,
                lead, w, h, words, lag, cells, row, dys, span_at, span_lo, span_hi, rows, a, b,
                prev, has_prev, cx, cy, reach, seeds, min_region_px, out, counted, has_counted,
                runs, parent, counts):  # fmt: skip
    """The classical tracker's whole pass over the window (rows y0 .. y0 + h, columns x0 ..
    x0 + w) of a frame in one call: :func:`~kerchief.segmentation.track_kernel.
    candidate_words`, the closing and opening (:mod:`~kerchief.segmentation.bitmorph`'s,
    result in ``b``), :func:`label` and :func:`choose_paint` into ``out`` (the window of
    the frame's mask), the kept pixels' depths counted from ``counted`` (uint16, with
    ``has_counted``). Scratch arrays are flat, of at least the window's sizes. Returns
    :func:`choose_paint`'s tuple and the kept pixels on the frame's edge
    (:func:`edge_pixels`; 0 unless painted)."""
    nw = (w + 63) // 64
    words2 = words[: h * nw].reshape(h, nw)
    tk.candidate_words(color, y0, x0, lut, depth, dy0, dx0, has_depth, float_depth, lo, hi,
                       behind, lead, w, words2, lag, cells, row)  # fmt: skip
    n_rows = span_lo.size * h * nw
    rows3 = rows[:n_rows].reshape(span_lo.size, h, nw)
    a2, b2 = a[: h * nw].reshape(h, nw), b[: h * nw].reshape(h, nw)
    bitmorph._close_open_bits(words2, w, dys, span_at, span_lo, span_hi, rows3, a2, b2)
    most = h * (w // 2 + 1)
    runs2 = runs[: 4 * most].reshape(most, 4)
    nr, n, stats, first, overlap = label(b2, w, prev, y0, x0, has_prev, runs2, parent)
    if n == 0:
        return 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0
    shape = np.empty(3)
    shape[0], shape[1], shape[2] = cx, cy, reach
    return choose_paint(runs2, nr, stats, first, overlap, has_prev, shape, seeds, x0, y0,
                        min_region_px, out, counted, has_counted, counts.reshape(4, 65536),
                        color.shape[0], color.shape[1])  # fmt: skip
