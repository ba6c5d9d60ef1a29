"""The compiled path of :func:`kerchief.segmentation.soft_edge.edge_coverage`.

The reference blurs the whole box twice (cloth and background colour sums, four channels
each) to read the local means at the band's pixels only. Here they are computed at those
pixels alone, separably: per box row, the vertical pass runs over the runs of columns
within the kernel's reach of a band pixel of that row (contiguous, so it packs), the
horizontal pass at the band pixels themselves; OpenCV's kernel and reflect-101 border,
float64 like the reference. The masks (band, sure cloth, sure background) come from
bit-packed morphology (:mod:`kerchief.segmentation.bitmorph`), OpenCV's bit for bit.
tests/segmentation/test_soft_edge.py holds the two equal.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _vertical(planes, fg, bg, r, a, b, g, acc):
    """acc[:, c] for c in [a, b): the 8 channel sums (cloth r, g, b, weight; background r,
    g, b, weight) of column c blurred vertically at row r; planes (3, h, w) the colour."""
    h = fg.shape[0]
    k = g.size // 2
    for q in range(8):
        row = acc[q]
        for c in range(a, b):
            row[c] = 0.0
    for t in range(g.size):
        p = r + t - k
        while p < 0 or p >= h:
            p = -p if p < 0 else 2 * h - 2 - p
        gt = g[t]
        # one small loop per channel (three unit-stride streams each): LLVM packs it; one
        # loop for all eight streams would need more overlap checks than it will emit
        for q in range(2):
            w = fg[p, a:b] if q == 0 else bg[p, a:b]
            for ch in range(3):
                x, out = planes[ch, p, a:b], acc[4 * q + ch, a:b]
                for c in range(b - a):
                    out[c] += (gt * w[c]) * np.float64(x[c])
            out = acc[4 * q + 3, a:b]
            for c in range(b - a):
                out[c] += gt * w[c]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def band_fractions(img, planes, band, fg, bg, g, min_contrast, out, acc):
    """out[r, c] = the cloth's colour fraction at each band pixel where it can be read
    (both means defined, contrast above ``min_contrast``), clipped to [0, 1] (float32);
    other pixels are left as they are. img (h, w, 3) the box's colour, planes (3, h, w) the
    same channel by channel; band, fg, bg (h, w) 0/1; acc (8, w) scratch."""
    h, w = band.shape
    k = g.size // 2
    sums = np.empty(8)
    for r in range(h):
        br = band[r]
        # runs of columns within reach of a band pixel of this row
        a, b = -1, -1
        for c in range(w + 1):
            if c < w and br[c]:
                lo, hi = max(c - k, 0), min(c + k + 1, w)
                if a < 0:
                    a, b = lo, hi
                elif lo <= b:
                    b = hi
                else:
                    _vertical(planes, fg, bg, r, a, b, g, acc)
                    a, b = lo, hi
            elif c == w and a >= 0:
                _vertical(planes, fg, bg, r, a, b, g, acc)
        if a < 0:
            continue
        for c in range(w):
            if not br[c]:
                continue
            h0 = h1 = h2 = h3 = h4 = h5 = h6 = h7 = 0.0  # registers, not memory
            for t in range(g.size):
                p = c + t - k
                while p < 0 or p >= w:
                    p = -p if p < 0 else 2 * w - 2 - p
                gt = g[t]
                h0 += gt * acc[0, p]
                h1 += gt * acc[1, p]
                h2 += gt * acc[2, p]
                h3 += gt * acc[3, p]
                h4 += gt * acc[4, p]
                h5 += gt * acc[5, p]
                h6 += gt * acc[6, p]
                h7 += gt * acc[7, p]
            sums[0], sums[1], sums[2], sums[3] = h0, h1, h2, h3
            sums[4], sums[5], sums[6], sums[7] = h4, h5, h6, h7
            f_w, b_w = sums[3], sums[7]
            fs, bs = max(f_w, 1e-6), max(b_w, 1e-6)
            d2, num = 0.0, 0.0
            for q in range(3):
                f, bb = sums[q] / fs, sums[4 + q] / bs
                d = f - bb
                d2 += d * d
                num += (np.float64(np.float32(img[r, c, q])) - bb) * d
            if f_w > 1e-3 and b_w > 1e-3 and d2 > min_contrast * min_contrast:
                alpha = num / max(d2, 1e-6)
                out[r, c] = np.float32(min(max(alpha, 0.0), 1.0))
