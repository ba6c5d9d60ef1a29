"""The compiled path of :func:`kerchief.segmentation.soft_edge.edge_coverage`.

The reference blurs the whole box twice (cloth and background colour sums, four channels
each) to read the local means at the band's pixels only. Here they are computed at those
pixels alone, separably: per box row, the vertical pass runs over the runs of columns
within the kernel's reach of a band pixel of that row, the horizontal pass at the band
pixels themselves; OpenCV's kernel and reflect-101 border, float64 like the reference.

The eight summed channels (cloth r, g, b, weight; background r, g, b, weight) are first
written per box pixel the vertical pass reads (those within the kernel's reach of a band
pixel), interleaved, as the colour times the 0/1 mask (exact in the colour's own type;
an 8-bit colour as whole 32-bit RGBA pixels ANDed with the mask's all-ones, packed): a
pass is then one contiguous multiply-add stream over 8 x the run's columns (packed, one
conversion an element), five taps a stream (one load and store of the sums per five
taps, the additions in tap order), and the horizontal pass reads a tap's eight sums as
one 64-byte vector. Each sum is formed in the same order with the same products as the
reference's separable filter ``(g_t w) x == g_t (w x)`` for w in {0, 1}), so the
fractions are those of the plain tap-after-tap version before it, bit for bit.
The masks (band, sure cloth, sure background) come from bit-packed morphology
(:mod:`kerchief.segmentation.bitmorph`), OpenCV's bit for bit, in the same compiled call,
and are read here as those 64-pixel words (no unpacked copies; empty words skipped whole).
tests/segmentation/test_soft_edge.py holds the two equal.
"""

from __future__ import annotations

import numba
import numpy as np
from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros

from kerchief.segmentation.bitmorph import morph_bits

CHANNELS = 8  # cloth r, g, b, weight; background r, g, b, weight
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT, inline="always")
def _bit(row, c):
    """Pixel c of a bit-packed row (:func:`kerchief.segmentation.bitmorph.pack`), 0/1 uint8."""
    return np.uint8((row[c >> 6] >> np.uint64(c & 63)) & np.uint64(1))


@numba.njit(**_JIT, inline="always")
def _reflect(p, n):
    """OpenCV's reflect-101 index of p in [0, n)."""
    while p < 0 or p >= n:
        p = -p if p < 0 else 2 * n - 2 - p
    return p


@numba.njit(**_JIT)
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


@numba.njit(**_JIT)
def reach_rows(band, w, k, need):
    """need[p]: the columns within k of a band pixel of a row r with p among r's vertical
    taps (reflect-101), as bit-packed rows: the box pixels the vertical pass reads."""
    h, nw = band.shape
    keep = ~np.uint64(0) >> np.uint64((64 - w % 64) % 64)  # the last word's pixels
    row, grown = np.empty(nw, np.uint64), np.empty(nw, np.uint64)
    need[:, :] = 0
    for r in range(h):
        for i in range(nw):
            row[i] = band[r, i]
        row[nw - 1] &= keep
        grown_px = 0  # radius 0 -> 1 -> 4 -> 13 (capped at k): each step ORs the row
        while grown_px < k:  # shifted by s either way, s <= 2 radius + 1 leaves no gap
            s = min(2 * grown_px + 1, k - grown_px, 63)
            sh, back = np.uint64(s), np.uint64(64 - s)
            for i in range(nw):
                before = row[i - 1] if i > 0 else np.uint64(0)
                after = row[i + 1] if i + 1 < nw else np.uint64(0)
                grown[i] = row[i] | (row[i] << sh) | (before >> back)
                grown[i] |= (row[i] >> sh) | (after << back)
            for i in range(nw):
                row[i] = grown[i]
            grown_px += s
        row[nw - 1] &= keep
        if not row.any():
            continue
        for t in range(2 * k + 1):
            p = _reflect(r + t - k, h)
            for i in range(nw):
                need[p, i] |= row[i]


@numba.njit(**_JIT)
def masked_planes(img, fg, bg, need, planes):
    """planes[r, c * 8 + q]: the colour times the cloth mask (q 0..2), the mask (3), the
    colour times the background mask (4..6), the mask (7), at the pixels between the first
    and last bit of each word of ``need`` (others are left as they are); img (h, w, 3);
    fg, bg, need the masks as bit-packed rows (h, ceil(w / 64)) uint64."""
    h, w = img.shape[0], img.shape[1]
    for r in range(h):
        row, fr, bgr = planes[r], fg[r], bg[r]
        for i in range(fr.size):
            x = need[r, i]
            if x == 0:
                continue
            fw, bw = fr[i], bgr[i]  # a word's 64 pixels from two registers
            for j in range(int(trailing_zeros(x)), min(64 - int(leading_zeros(x)), w - i * 64)):
                c, sh = i * 64 + j, np.uint64(j)
                f = np.uint8((fw >> sh) & np.uint64(1))
                b = np.uint8((bw >> sh) & np.uint64(1))
                o = c * CHANNELS
                for q in range(3):
                    x3 = img[r, c, q]
                    row[o + q] = x3 * f
                    row[o + 4 + q] = x3 * b
                row[o + 3] = f
                row[o + 7] = b


@numba.njit(**_JIT)
def masked_planes_rgba(rgba, fg, bg, need, planes):
    """:func:`masked_planes` of an 8-bit colour given as (h, w) uint32 RGBA (OpenCV's
    RGB2RGBA, alpha 255): a pixel's four bytes ANDed with each mask bit's all-ones (alpha
    cut to 1, the weight), one 64-bit pixel of planes (h, w * 8) uint8 a column (packed)."""
    h, nw = fg.shape
    w = rgba.shape[1]
    low = np.uint32(0x01FFFFFF)  # alpha 255 & low: the weight 1
    bits = np.empty((2, 64), np.uint32)
    mf, mb = bits[0], bits[1]
    for r in range(h):
        row, src = planes[r].view(np.uint64), rgba[r]
        for i in range(nw):
            x = need[r, i]
            if x == 0:
                continue
            fw, bw = fg[r, i], bg[r, i]
            for j in range(64):  # the word's bits as all-ones or zero lanes (packed)
                sh = np.uint64(j)
                mf[j] = (np.uint32(0) - np.uint32((fw >> sh) & np.uint64(1))) & low
                mb[j] = (np.uint32(0) - np.uint32((bw >> sh) & np.uint64(1))) & low
            j0 = int(trailing_zeros(x))
            j1 = min(64 - int(leading_zeros(x)), w - i * 64)
            c0, c1 = i * 64 + j0, i * 64 + j1
            d, s, f2, b2 = row[c0:c1], src[c0:c1], mf[j0:j1], mb[j0:j1]
            for j in range(c1 - c0):
                d[j] = np.uint64(s[j] & f2[j]) | (np.uint64(s[j] & b2[j]) << np.uint64(32))


@numba.njit(**_JIT)
def _vertical(planes, r, a, b, g, acc):
    """acc[c * 8 + q] for c in [a, b): the eight channel sums of column c blurred
    vertically at row r (reflect-101); planes (h, w * 8) from :func:`masked_planes`. Five
    taps a stream, their terms added to the sum in tap order (as five passes would)."""
    h = planes.shape[0]
    k = g.size // 2
    lo, hi = a * CHANNELS, b * CHANNELS
    out = acc[lo:hi]
    for j in range(hi - lo):
        out[j] = 0.0
    t = 0
    while t + 5 <= g.size:
        g0, g1, g2, g3, g4 = g[t], g[t + 1], g[t + 2], g[t + 3], g[t + 4]
        s0 = planes[_reflect(r + t - k, h), lo:hi]
        s1 = planes[_reflect(r + t + 1 - k, h), lo:hi]
        s2 = planes[_reflect(r + t + 2 - k, h), lo:hi]
        s3 = planes[_reflect(r + t + 3 - k, h), lo:hi]
        s4 = planes[_reflect(r + t + 4 - k, h), lo:hi]
        for j in range(hi - lo):
            out[j] = (
                out[j]
                + g0 * np.float64(s0[j])
                + g1 * np.float64(s1[j])
                + g2 * np.float64(s2[j])
                + g3 * np.float64(s3[j])
                + g4 * np.float64(s4[j])
            )
        t += 5
    while t < g.size:
        gt = g[t]
        src = planes[_reflect(r + t - k, h), lo:hi]
        for j in range(hi - lo):
            out[j] += gt * np.float64(src[j])
        t += 1


@numba.njit(**_JIT)
def _horizontal(acc, a, b, w, g, out):
    """out[c * 8 + q] for the band pixels c in [a, b): the vertical sums around c blurred
    horizontally, tap after tap as the reference (reflect-101). Where every tap falls
    inside the row, contiguous multiply-add streams over 8 x the run, five taps a stream
    (packed); within the kernel's reach of the box's two ends, pixel by pixel, reflected."""
    k = g.size // 2
    i0, i1 = max(a, k), min(b, w - k)
    if i0 < i1:
        lo, hi = i0 * CHANNELS, i1 * CHANNELS
        dst = out[lo:hi]
        for j in range(hi - lo):
            dst[j] = 0.0
        t = 0
        while t + 5 <= g.size:
            g0, g1, g2, g3, g4 = g[t], g[t + 1], g[t + 2], g[t + 3], g[t + 4]
            o = lo + (t - k) * CHANNELS
            s0 = acc[o : o + hi - lo]
            s1 = acc[o + CHANNELS : o + CHANNELS + hi - lo]
            s2 = acc[o + 2 * CHANNELS : o + 2 * CHANNELS + hi - lo]
            s3 = acc[o + 3 * CHANNELS : o + 3 * CHANNELS + hi - lo]
            s4 = acc[o + 4 * CHANNELS : o + 4 * CHANNELS + hi - lo]
            for j in range(hi - lo):
                dst[j] = dst[j] + g0 * s0[j] + g1 * s1[j] + g2 * s2[j] + g3 * s3[j] + g4 * s4[j]
            t += 5
        while t < g.size:
            gt, off = g[t], (t - k) * CHANNELS
            src = acc[lo + off : hi + off]
            for j in range(hi - lo):
                dst[j] += gt * src[j]
            t += 1
    for c in range(a, b):
        if i0 <= c < i1:
            continue
        dst = out[c * CHANNELS : (c + 1) * CHANNELS]
        for q in range(CHANNELS):
            dst[q] = 0.0
        for t in range(g.size):
            p = _reflect(c + t - k, w)
            gt = g[t]
            for q in range(CHANNELS):
                dst[q] += gt * acc[p * CHANNELS + q]


@numba.njit(**_JIT)
def band_fractions(img, rgba, band, fg, bg, g, min_contrast, out, planes, acc):
    """out[r, c] = the cloth's colour fraction at each band pixel where it can be read
    (both means defined, contrast above ``min_contrast``), clipped to [0, 1] (float32);
    other pixels are left as they are. img (h, w, 3) the box's colour (rgba: the same as
    (h, w) uint32 RGBA when it is 8-bit, else empty); band, fg, bg the masks as
    bit-packed rows (h, ceil(w / 64)) uint64; planes (h, w * 8) of img's type and acc
    (2 w * 8) float64 scratch."""
    h, w = img.shape[0], img.shape[1]
    k = g.size // 2
    need = np.empty_like(band)
    reach_rows(band, w, k, need)
    if rgba.shape[0]:
        masked_planes_rgba(rgba, fg, bg, need, planes)
    else:
        masked_planes(img, fg, bg, need, planes)
    vert, sums = acc[: w * CHANNELS], acc[w * CHANNELS : 2 * w * CHANNELS]
    cols = np.empty(w, np.int64)
    for r in range(h):
        n = _set_bits(band[r], w, cols)  # the band's pixels in this row, in order
        i = 0
        while i < n:  # a run of columns within reach of band pixels cols[i:j]
            a, b, j = max(cols[i] - k, 0), min(cols[i] + k + 1, w), i + 1
            while j < n and cols[j] - k <= b:
                b, j = min(cols[j] + k + 1, w), j + 1
            _vertical(planes, r, a, b, g, vert)
            start = i  # the band's runs among them, blurred horizontally
            for e in range(i + 1, j + 1):
                if e == j or cols[e] != cols[e - 1] + 1:
                    _horizontal(vert, cols[start], cols[e - 1] + 1, w, g, sums)
                    start = e
            for e in range(i, j):
                _fraction(img, r, cols[e], sums, min_contrast, out)
            i = j


@numba.njit(**_JIT, inline="always")
def _fraction(img, r, c, sums, min_contrast, out):
    """out[r, c]: the fraction from pixel c's eight blurred sums, where it can be read."""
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


@numba.njit(**_JIT)
def coverage(words, w, near, far, img, rgba, g, min_contrast, out, planes, acc):
    """The band's fractions (:func:`band_fractions`) into out (h, w) float32, the box's
    mask as 0/1, with the band (dilation less erosion by the ``near`` element) and the
    sure cloth (background) masks (erosion, complement of the dilation, by ``far``;
    elements as :func:`kerchief.segmentation.bitmorph.ellipse`) of the mask as bit-packed
    ``words`` (h, ceil(w / 64)) uint64 (its bits past a row's end are overwritten)."""
    h, nw = words.shape
    spans = max(near[2].size, far[2].size)
    rows = np.empty((spans, h, nw), np.uint64)
    band, inner = np.empty_like(words), np.empty_like(words)
    fg, bg = np.empty_like(words), np.empty_like(words)
    morph_bits(words, w, near[0], near[1], near[2], near[3], False, rows, band)
    morph_bits(words, w, near[0], near[1], near[2], near[3], True, rows, inner)
    morph_bits(words, w, far[0], far[1], far[2], far[3], True, rows, fg)
    morph_bits(words, w, far[0], far[1], far[2], far[3], False, rows, bg)
    for r in range(h):
        for i in range(nw):
            band[r, i] &= ~inner[r, i]
            bg[r, i] = ~bg[r, i]
    band_fractions(img, rgba, band, fg, bg, g, min_contrast, out, planes, acc)
