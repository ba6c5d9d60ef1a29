"""The compiled path of :func:`kerchief.segmentation.soft_edge.edge_coverage`.

The reference blurs the whole box twice (cloth and background colour sums, four channels
each) to read the local means at the band's pixels only. Here they are computed at those
pixels alone, separably: per box row, the vertical pass runs over the runs of columns
within the kernel's reach of a band pixel of that row, the horizontal pass at the band
pixels themselves; OpenCV's kernel and reflect-101 border, float64 like the reference.

The eight summed channels (cloth r, g, b, weight; background r, g, b, weight) are first
written once per box pixel, interleaved, as the colour times the 0/1 mask (exact in the
colour's own type): the vertical pass is then one contiguous multiply-add stream over
8 x the run's columns (packed, one conversion an element), and the horizontal pass reads a
tap's eight sums as one 64-byte vector. Each sum is formed in the same order with the same
products as the reference's separable filter ``(g_t w) x == g_t (w x)`` for w in {0, 1}),
so the fractions are those of the per-channel version before it, bit for bit.
The masks (band, sure cloth, sure background) come from bit-packed morphology
(:mod:`kerchief.segmentation.bitmorph`), OpenCV's bit for bit, and are read here as those
64-pixel words (no unpacked copies; a band row's empty words are skipped whole).
tests/segmentation/test_soft_edge.py holds the two equal.
"""

from __future__ import annotations

import numba
import numpy as np

CHANNELS = 8  # cloth r, g, b, weight; background r, g, b, weight


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _bit(row, c):
    """Pixel c of a bit-packed row (:func:`kerchief.segmentation.bitmorph.pack`), 0/1 uint8."""
    return np.uint8((row[c >> 6] >> np.uint64(c & 63)) & np.uint64(1))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _set_bits(row, w, cols):
    """The columns < w whose bit is set in a bit-packed row, ascending, into cols; their
    count. Empty words are skipped whole."""
    n = 0
    for i in range(row.size):
        if row[i] == 0:
            continue
        for c in range(i * 64, min(i * 64 + 64, w)):
            if _bit(row, c):
                cols[n] = c
                n += 1
    return n


@numba.njit(cache=True, nogil=True, error_model="numpy")
def masked_planes(img, fg, bg, planes):
    """planes[r, c * 8 + q]: the colour times the cloth mask (q 0..2), the mask (3), the
    colour times the background mask (4..6), the mask (7); img (h, w, 3); fg, bg the
    masks as bit-packed rows (h, ceil(w / 64)) uint64."""
    h, w = img.shape[0], img.shape[1]
    for r in range(h):
        row, fr, bgr = planes[r], fg[r], bg[r]
        for i in range(fr.size):
            fw, bw = fr[i], bgr[i]  # a word's 64 pixels from two registers
            for j in range(min(64, w - i * 64)):
                c, sh = i * 64 + j, np.uint64(j)
                f = np.uint8((fw >> sh) & np.uint64(1))
                b = np.uint8((bw >> sh) & np.uint64(1))
                o = c * CHANNELS
                for q in range(3):
                    x = img[r, c, q]
                    row[o + q] = x * f
                    row[o + 4 + q] = x * b
                row[o + 3] = f
                row[o + 7] = b


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _vertical(planes, r, a, b, g, acc):
    """acc[c * 8 + q] for c in [a, b): the eight channel sums of column c blurred
    vertically at row r (reflect-101); planes (h, w * 8) from :func:`masked_planes`."""
    h = planes.shape[0]
    k = g.size // 2
    lo, hi = a * CHANNELS, b * CHANNELS
    out = acc[lo:hi]
    for j in range(hi - lo):
        out[j] = 0.0
    for t in range(g.size):
        p = r + t - k
        while p < 0 or p >= h:
            p = -p if p < 0 else 2 * h - 2 - p
        gt = g[t]
        src = planes[p, lo:hi]
        for j in range(hi - lo):
            out[j] += gt * np.float64(src[j])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _horizontal(acc, a, b, w, g, out):
    """out[c * 8 + q] for the band pixels c in [a, b): the vertical sums around c blurred
    horizontally, tap after tap as the reference (reflect-101). Where every tap falls
    inside the row, one contiguous multiply-add stream over 8 x the run a tap (packed);
    within the kernel's reach of the box's two ends, pixel by pixel, reflected."""
    k = g.size // 2
    i0, i1 = max(a, k), min(b, w - k)
    if i0 < i1:
        lo, hi = i0 * CHANNELS, i1 * CHANNELS
        dst = out[lo:hi]
        for j in range(hi - lo):
            dst[j] = 0.0
        for t in range(g.size):
            gt, off = g[t], (t - k) * CHANNELS
            src = acc[lo + off : hi + off]
            for j in range(hi - lo):
                dst[j] += gt * src[j]
    for c in range(a, b):
        if i0 <= c < i1:
            continue
        dst = out[c * CHANNELS : (c + 1) * CHANNELS]
        for q in range(CHANNELS):
            dst[q] = 0.0
        for t in range(g.size):
            p = c + t - k
            while p < 0 or p >= w:
                p = -p if p < 0 else 2 * w - 2 - p
            gt = g[t]
            for q in range(CHANNELS):
                dst[q] += gt * acc[p * CHANNELS + q]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def band_fractions(img, band, fg, bg, g, min_contrast, out, planes, acc):
    """out[r, c] = the cloth's colour fraction at each band pixel where it can be read
    (both means defined, contrast above ``min_contrast``), clipped to [0, 1] (float32);
    other pixels are left as they are. img (h, w, 3) the box's colour; band, fg, bg the
    masks as bit-packed rows (h, ceil(w / 64)) uint64; planes (h, w * 8) of img's type and
    acc (2 w * 8) float64 scratch."""
    h, w = img.shape[0], img.shape[1]
    k = g.size // 2
    masked_planes(img, fg, bg, planes)
    vert, sums = acc[: w * CHANNELS], acc[w * CHANNELS : 2 * w * CHANNELS]
    cols = np.empty(w, np.int64)
    for r in range(h):
        n = _set_bits(band[r], w, cols)  # the band's pixels in this row, in order
        if n == 0:
            continue
        # runs of columns within reach of a band pixel of this row
        a, b = max(cols[0] - k, 0), min(cols[0] + k + 1, w)
        for i in range(1, n):
            lo, hi = max(cols[i] - k, 0), min(cols[i] + k + 1, w)
            if lo <= b:
                b = hi
            else:
                _vertical(planes, r, a, b, g, vert)
                a, b = lo, hi
        _vertical(planes, r, a, b, g, vert)
        start = cols[0]  # the band's runs in this row, blurred horizontally
        for i in range(1, n + 1):
            if i == n or cols[i] != cols[i - 1] + 1:
                _horizontal(vert, start, cols[i - 1] + 1, w, g, sums)
                if i < n:
                    start = cols[i]
        for i in range(n):
            c = cols[i]
            o = c * CHANNELS
            f_w, b_w = sums[o + 3], sums[o + 7]
            fs, bs = max(f_w, 1e-6), max(b_w, 1e-6)
            d2, num = 0.0, 0.0
            for q in range(3):
                f, bb = sums[o + q] / fs, sums[o + 4 + q] / bs
                d = f - bb
                d2 += d * d
                num += (np.float64(np.float32(img[r, c, q])) - bb) * d
            if f_w > 1e-3 and b_w > 1e-3 and d2 > min_contrast * min_contrast:
                alpha = num / max(d2, 1e-6)
                out[r, c] = np.float32(min(max(alpha, 0.0), 1.0))
