"""The compiled path of :func:`kerchief.segmentation.soft_edge.edge_coverage`.

The reference blurs the whole box twice (cloth and background colour sums, four channels
each) to read the local means at the band's pixels only. Here they are computed at those
pixels alone, separably: per box row, the vertical pass runs over the runs of columns
within the kernel's reach of a band pixel of that row (contiguous, so it packs), the
horizontal pass at the band pixels themselves; OpenCV's kernel and reflect-101 border,
float64 like the reference. The masks (band, sure cloth, sure background) are OpenCV's
morphology, as in the reference. tests/segmentation/test_soft_edge.py holds the two equal.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _vertical(img, fg, bg, r, a, b, g, acc):
    """acc[:, c] for c in [a, b): the 8 channel sums (cloth r, g, b, weight; background r,
    g, b, weight) of column c blurred vertically at row r."""
    h = img.shape[0]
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
        # one view per channel and the run's slice: unit-stride loops that pack
        i0, i1, i2 = img[p, a:b, 0], img[p, a:b, 1], img[p, a:b, 2]
        fp, bp = fg[p, a:b], bg[p, a:b]
        s0, s1, s2, s3 = acc[0, a:b], acc[1, a:b], acc[2, a:b], acc[3, a:b]
        s4, s5, s6, s7 = acc[4, a:b], acc[5, a:b], acc[6, a:b], acc[7, a:b]
        for c in range(b - a):
            wf, wb = gt * fp[c], gt * bp[c]
            x0, x1, x2 = np.float64(i0[c]), np.float64(i1[c]), np.float64(i2[c])
            s0[c] += wf * x0
            s1[c] += wf * x1
            s2[c] += wf * x2
            s3[c] += wf
            s4[c] += wb * x0
            s5[c] += wb * x1
            s6[c] += wb * x2
            s7[c] += wb


@numba.njit(cache=True, nogil=True, error_model="numpy")
def band_fractions(img, band, fg, bg, g, min_contrast, out, acc):
    """out[r, c] = the cloth's colour fraction at each band pixel where it can be read
    (both means defined, contrast above ``min_contrast``), clipped to [0, 1] (float32);
    other pixels are left as they are. img (h, w, 3) the box's colour; band, fg, bg (h, w)
    0/1; acc (8, w) scratch."""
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
                    _vertical(img, fg, bg, r, a, b, g, acc)
                    a, b = lo, hi
            elif c == w and a >= 0:
                _vertical(img, fg, bg, r, a, b, g, acc)
        if a < 0:
            continue
        for c in range(w):
            if not br[c]:
                continue
            for q in range(8):
                sums[q] = 0.0
            for t in range(g.size):
                p = c + t - k
                while p < 0 or p >= w:
                    p = -p if p < 0 else 2 * w - 2 - p
                for q in range(8):
                    sums[q] += g[t] * acc[q, p]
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
