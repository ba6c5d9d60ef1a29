"""Dilation and erosion by OpenCV's elliptic structuring elements on bit-packed rows.

A 0/1 image is packed 64 pixels to a word (``np.packbits``, little-endian bit order); an
ellipse is one span of columns per row offset, so a dilation (erosion) is, per row, the OR
(AND) of the row's words shifted across each distinct span, then the word-wise OR (AND)
of those rows at each row offset: a few word operations per 64 pixels, which LLVM packs
further into vector instructions. The border is OpenCV's default (outside counts as 0 for
dilation, 1 for erosion), so the results are ``cv2.dilate`` / ``cv2.erode``'s bit for bit
(tests/segmentation/test_track_kernel.py, test_soft_edge.py). The classical tracker's
closing and opening and the soft edge's band and sure masks use it.
"""

from __future__ import annotations

import functools

import cv2
import numba
import numpy as np

from kerchief.metrics.kernel_common import thread_buffer

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
Element = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@functools.cache
def ellipse(size: int) -> Element:
    """OpenCV's ``MORPH_ELLIPSE`` element of ``size`` (anchor at its centre, size // 2) as
    (row offsets, span index of each row, span start and end column offsets)."""
    ys, xs = np.nonzero(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    anchor = size // 2
    rows = np.unique(ys)  # each row of an ellipse is one span of columns
    spans = [(xs[ys == r].min() - anchor, xs[ys == r].max() - anchor) for r in rows]
    distinct = sorted(set(spans))
    out = (
        (rows - anchor).astype(np.int64),
        np.array([distinct.index(sp) for sp in spans], np.int64),
        np.array([lo for lo, _ in distinct], np.int64),
        np.array([hi for _, hi in distinct], np.int64),
    )
    for a in out:
        a.flags.writeable = False
    return out


def pack(mask: np.ndarray) -> np.ndarray:
    """(h, ceil(w / 64)) uint64 words of a 0/1 (or bool) image, bit b of word i = pixel
    64 i + b; bits past the row's end are 0."""
    h, w = mask.shape
    nw = (w + 63) // 64
    out = np.zeros((h, nw * 8), np.uint8)
    out[:, : (w + 7) // 8] = np.packbits(mask.view(np.uint8), axis=1, bitorder="little")
    return out.view(np.uint64)


def unpack(words: np.ndarray, w: int) -> np.ndarray:
    """The (h, w) 0/1 uint8 image of packed ``words``."""
    return np.unpackbits(words.view(np.uint8), axis=1, count=w, bitorder="little")


def morph(words: np.ndarray, w: int, element: Element, erosion: bool) -> np.ndarray:
    """Dilation (erosion) of packed ``words`` (a ``w``-pixel-wide image) by ``element``;
    new words (the input's bits past the row's end are overwritten)."""
    h, nw = words.shape
    n = element[2].size * h * nw
    rows = thread_buffer("morph_rows", n, np.uint64)[:n].reshape(-1, h, nw)
    out = np.empty_like(words)
    morph_bits(words, w, *element, erosion, rows, out)
    return out


def close_open(words: np.ndarray, w: int, element: Element) -> np.ndarray:
    """Closing then opening of packed ``words`` by ``element`` in one compiled call; the
    result is a thread's scratch array, valid until the next call (``words``' bits past
    the row's end are overwritten)."""
    h, nw = words.shape
    n = element[2].size * h * nw
    rows = thread_buffer("morph_rows", n, np.uint64)[:n].reshape(-1, h, nw)
    a = thread_buffer("morph_a", h * nw, np.uint64)[: h * nw].reshape(h, nw)
    b = thread_buffer("morph_b", h * nw, np.uint64)[: h * nw].reshape(h, nw)
    _close_open_bits(words, w, *element, rows, a, b)
    return b


@numba.njit(**_JIT)
def _close_open_bits(src, w, dys, span_at, span_lo, span_hi, rows, a, b):
    morph_bits(src, w, dys, span_at, span_lo, span_hi, False, rows, a)  # closing
    morph_bits(a, w, dys, span_at, span_lo, span_hi, True, rows, b)
    morph_bits(b, w, dys, span_at, span_lo, span_hi, True, rows, a)  # opening
    morph_bits(a, w, dys, span_at, span_lo, span_hi, False, rows, b)


@numba.njit(**_JIT)
def morph_bits(src, w, dys, span_at, span_lo, span_hi, erosion, rows, out):
    """Dilation (``erosion`` False) or erosion of a bit-packed 0/1 image (h, nw) uint64,
    bit b of word i = pixel 64 i + b of a row ``w`` pixels wide, by the structuring
    element whose row t is offset ``dys[t]`` from the anchor and covers the column offsets
    span_lo[s]..span_hi[s] (s = span_at[t]), as OpenCV's: out(r, c) = max (min) of
    src(r + dy, c + dx) over the element, outside the image 0 (1). ``rows`` (n spans, h,
    nw) scratch: each row's span-wide OR (AND) once, then a few whole-row ORs (ANDs)."""
    h, nw = src.shape
    ones = ~np.uint64(0)
    fill = ones if erosion else np.uint64(0)
    tail = np.uint64(w % 64)
    if tail:  # bits past the row's end: the border's value
        keep = (np.uint64(1) << tail) - np.uint64(1)
        for r in range(h):
            src[r, nw - 1] = (src[r, nw - 1] | ~keep) if erosion else (src[r, nw - 1] & keep)
    # spans that all hold the anchor's column (an ellipse's) grown outward and shared,
    # where that takes fewer shifts a word than span by span (the 11 px ellipse: 10, 24)
    outward = span_hi.max() - span_lo.min()
    if span_lo.max() <= 0 <= span_hi.min() and outward < (span_hi - span_lo).sum():
        _span_rows_chained(src, span_lo, span_hi, erosion, fill, rows)
    else:
        _span_rows(src, span_lo, span_hi, erosion, fill, rows)
    for r in range(h):
        o = out[r]
        for i in range(nw):
            o[i] = fill
        for t in range(dys.size):
            p = r + dys[t]
            if p < 0 or p >= h:
                continue
            a = rows[span_at[t], p]
            if erosion:
                for i in range(nw):
                    o[i] &= a[i]
            else:
                for i in range(nw):
                    o[i] |= a[i]


@numba.njit(**_JIT)
def _span_rows(src, span_lo, span_hi, erosion, fill, rows):
    """rows[q, r]: the OR (AND) of row r of src shifted across span q, shift by shift."""
    h, nw = src.shape
    for q in range(span_lo.size):
        for r in range(h):
            row, acc = src[r], rows[q, r]
            for i in range(nw):
                acc[i] = row[i]
            for dx in range(span_lo[q], span_hi[q] + 1):
                if dx == 0:
                    continue
                for i in range(nw):
                    v = _shifted(row, i, dx, nw, fill)
                    acc[i] = (acc[i] & v) if erosion else (acc[i] | v)


@numba.njit(**_JIT)
def _span_rows_chained(src, span_lo, span_hi, erosion, fill, rows):
    """:func:`_span_rows` for spans lo <= 0 <= hi: per row, the OR (AND) of the shifts
    0..d grown one shift at a time to each span's hi, and of -d..0 to its -lo, the span
    being the two combined (as exact as shift by shift: OR and AND are associative)."""
    h, nw = src.shape
    by_hi, by_lo = np.argsort(span_hi), np.argsort(-span_lo)
    cur = np.empty(nw, np.uint64)
    for r in range(h):
        row = src[r]
        for half in range(2):
            for i in range(nw):
                cur[i] = row[i]
            d = 0
            for n in range(span_lo.size):
                q = by_hi[n] if half == 0 else by_lo[n]
                reach = span_hi[q] if half == 0 else -span_lo[q]
                while d < reach:
                    d += 1
                    dx = d if half == 0 else -d
                    for i in range(nw):
                        v = _shifted(row, i, dx, nw, fill)
                        cur[i] = (cur[i] & v) if erosion else (cur[i] | v)
                acc = rows[q, r]
                if half == 0:
                    for i in range(nw):
                        acc[i] = cur[i]
                elif erosion:
                    for i in range(nw):
                        acc[i] &= cur[i]
                else:
                    for i in range(nw):
                        acc[i] |= cur[i]


@numba.njit(**_JIT, inline="always")
def _shifted(row, i, dx, nw, fill):
    """Word i of ``row`` with pixel c taking pixel c + dx (0 < |dx| < 64); past the row's
    words, ``fill``."""
    if dx > 0:
        b = np.uint64(dx)
        nxt = row[i + 1] if i + 1 < nw else fill
        return (row[i] >> b) | (nxt << (np.uint64(64) - b))
    b = np.uint64(-dx)
    before = row[i - 1] if i > 0 else fill
    return (row[i] << b) | (before >> (np.uint64(64) - b))
