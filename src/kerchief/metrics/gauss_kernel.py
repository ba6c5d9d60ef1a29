"""OpenCV's separable Gaussian as compiled row and column passes (its own kernel, its
reflect-101 border), over whole contiguous rows so LLVM packs them; the area's (value,
weight) grid is blurred with them (tests/metrics/test_area_kernel.py holds the result
equal to ``cv2.GaussianBlur``'s)."""

from __future__ import annotations

import functools

import cv2
import numba
import numpy as np


@functools.cache
def gaussian_taps(sigma_px: float) -> np.ndarray:
    """OpenCV's own kernel for ``GaussianBlur(.., (k, k), sigma)``, k = 2 round(3 sigma) + 1
    (read-only: one array per sigma, shared)."""
    k = int(2 * round(3 * sigma_px) + 1)
    taps = cv2.getGaussianKernel(k, sigma_px, cv2.CV_64F).ravel().copy()
    taps.flags.writeable = False
    return taps


@numba.njit(cache=True, nogil=True, error_model="numpy")
def blur_rows(src, dst, ch, g, lo_px, hi_px):
    """dst = src (h, w * ch) filtered along each row by g (odd length), reflect-101 at the
    ends: one tap at a time over the row (contiguous, so it packs), then the few pixels
    whose taps reach past an end again, reflected. src's row r is zero outside pixels
    [lo_px[r], hi_px[r]) (empty: lo >= hi), so dst is computed only within the taps' reach
    of them and is exactly 0 elsewhere (each computed element as over the whole row)."""
    h, wc = src.shape
    w = wc // ch
    k = g.size // 2
    for r in range(h):
        s, d = src[r], dst[r]
        for j in range(wc):
            d[j] = 0.0
        if lo_px[r] >= hi_px[r]:
            continue
        a, b = max(0, lo_px[r] - k) * ch, min(w, hi_px[r] + k) * ch
        # four taps a pass (one load and store of the output per four taps); the ends
        # of the row, where a tap falls outside, are redone below
        t = 0
        while t + 4 <= g.size:
            g0, g1, g2, g3 = g[t], g[t + 1], g[t + 2], g[t + 3]
            o0 = (t - k) * ch
            lo, hi = max(a, -o0), min(b, wc - o0 - 3 * ch)
            dv = d[lo:hi]
            v0, v1 = s[lo + o0 : hi + o0], s[lo + o0 + ch : hi + o0 + ch]
            v2, v3 = s[lo + o0 + 2 * ch : hi + o0 + 2 * ch], s[lo + o0 + 3 * ch : hi + o0 + 3 * ch]
            for j in range(hi - lo):
                dv[j] += g0 * v0[j] + g1 * v1[j] + g2 * v2[j] + g3 * v3[j]
            t += 4
        while t < g.size:
            gt, off = g[t], (t - k) * ch
            lo, hi = max(a, -off), min(b, wc - off)
            dv, sv = d[lo:hi], s[lo + off : hi + off]
            for j in range(hi - lo):
                dv[j] += gt * sv[j]
            t += 1
        # an end's pixels reach (reflected) no further than 2k into the row: a row whose
        # pixels all lie farther in is 0 there, as the pass above left it
        left, right = lo_px[r] < 2 * k, hi_px[r] > w - 2 * k
        for e in range(2 * k):
            c = e if e < k else w - 2 * k + e
            if c < 0 or c >= w or (e >= k and c < k) or not (left if e < k else right):
                continue
            for q in range(ch):
                acc = 0.0
                for t in range(g.size):
                    p = c + t - k
                    while p < 0 or p >= w:
                        p = -p if p < 0 else 2 * w - 2 - p
                    acc += g[t] * s[p * ch + q]
                d[c * ch + q] = acc


@numba.njit(cache=True, nogil=True, error_model="numpy")
def blur_cols(src, dst, ch, g, lo_px, hi_px):
    """dst = src (h, w * ch) filtered along each column by g, reflect-101: whole rows at a
    time (contiguous, so the inner loop packs), in row r only at pixels [lo_px[r],
    hi_px[r]); the rest of dst is left as it was (where the caller reads nothing)."""
    h, wc = src.shape
    k = g.size // 2
    for r in range(h):
        a, b = lo_px[r] * ch, hi_px[r] * ch
        if a >= b:
            continue
        dv = dst[r, a:b]
        for j in range(b - a):
            dv[j] = 0.0
        t = 0
        while t < g.size:  # four taps (rows) a pass, as in blur_rows
            m = min(4, g.size - t)
            v0, v1, v2, v3 = src[reflect(r + t - k, h)], src[0], src[0], src[0]
            g0, g1, g2, g3 = g[t], 0.0, 0.0, 0.0
            if m > 1:
                v1, g1 = src[reflect(r + t + 1 - k, h)], g[t + 1]
            if m > 2:
                v2, g2 = src[reflect(r + t + 2 - k, h)], g[t + 2]
            if m > 3:
                v3, g3 = src[reflect(r + t + 3 - k, h)], g[t + 3]
            v0, v1, v2, v3 = v0[a:b], v1[a:b], v2[a:b], v3[a:b]
            if m == 4:
                for j in range(b - a):
                    dv[j] += g0 * v0[j] + g1 * v1[j] + g2 * v2[j] + g3 * v3[j]
            else:
                for j in range(b - a):
                    dv[j] += g0 * v0[j] + g1 * v1[j] + g2 * v2[j]
            t += m


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def reflect(p, n):
    """OpenCV's BORDER_REFLECT_101 index."""
    while p < 0 or p >= n:
        p = -p if p < 0 else 2 * n - 2 - p
    return p
