"""Small compiled helpers the measuring and segmenting kernels share: a thread's grow-only
scratch arrays, the box of a mask, and an in-place quickselect for medians."""

from __future__ import annotations

import threading

import numba
import numpy as np

_LOCAL = threading.local()


def thread_buffer(name: str, size: int, dtype, zero: bool = False) -> np.ndarray:
    """A thread's grow-only scratch array of at least ``size`` items (no per-frame allocation
    once the largest frame has been seen); ``zero``: allocated zeroed, for a user that
    keeps it zero between its calls (it clears what it wrote)."""
    buf = getattr(_LOCAL, name, None)
    if buf is None or buf.size < size:
        buf = (np.zeros if zero else np.empty)(max(size, 1), dtype)
        setattr(_LOCAL, name, buf)
    return buf


@numba.njit(cache=True, nogil=True, error_model="numpy")
def select(a, n, k):
    """In-place quickselect: afterwards a[k] is the k-th smallest of a[:n], a[:k] <= a[k]."""
    lo, hi = 0, n - 1
    while hi > lo:
        mid = (lo + hi) // 2  # median of three as the pivot
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[hi] < a[mid]:
            a[hi], a[mid] = a[mid], a[hi]
        pivot = a[mid]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def middle(a, n):
    """The two middle values (lower, upper) of a[:n] (equal when n is odd); reorders a."""
    k = n // 2
    hi = select(a, n, k)
    if n % 2 == 1:
        return hi, hi
    lo = a[0]
    for i in range(1, k):
        lo = max(lo, a[i])
    return lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def bbox(image):
    """(r0, r1, c0, c1), half-open, of the pixels > 0; (0, 0, 0, 0) when there are none.
    Each row is first reduced to "any" (a loop that packs), and only rows with a pixel are
    searched for their first and last one."""
    h, w = image.shape
    r0, r1, c0, c1 = h, 0, w, 0
    for r in range(h):
        row = image[r]
        on = False
        for c in range(w):
            on |= row[c] > 0
        if not on:
            continue
        lo, hi = 0, w - 1
        while not row[lo] > 0:
            lo += 1
        while not row[hi] > 0:
            hi -= 1
        r0, r1, c0, c1 = min(r0, r), r + 1, min(c0, lo), max(c1, hi + 1)
    return (r0, r1, c0, c1) if r1 > 0 else (0, 0, 0, 0)
