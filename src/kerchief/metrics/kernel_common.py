"""Small compiled helpers the measuring and segmenting kernels share: a thread's grow-only
scratch arrays, the box of a mask, an in-place quickselect for medians and the middle of
counted integers."""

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
def _middle_select(a, n):
    """The two middle values (lower, upper) of a[:n] by quickselect; reorders a."""
    k = n // 2
    hi = select(a, n, k)
    if n % 2 == 1:
        return hi, hi
    lo = a[0]
    for i in range(1, k):
        lo = max(lo, a[i])
    return lo, hi


_SAMPLE = 1024  # the bracket's sample: its middle +- ~4 binomial sigmas holds the median


@numba.njit(cache=True, nogil=True, error_model="numpy")
def middle(a, n, spare):
    """The two middle values (lower, upper) of a[:n] (equal when n is odd); reorders a
    (below 4 096 values, or where the bracket misses), ``spare`` (>= n values) scratch.

    Exact order statistics, found without a quickselect over all n: a bracket [lo, hi]
    from a strided sample (its two ranks selected, not the sample sorted), one pass
    counting what lies below it while it copies what lies inside to the front of
    ``spare`` (a store per value, none read back; packed), then a quickselect of those
    few. Where the bracket misses the middle (it cannot for n > ~10 k unless the data are
    adversarial), the quickselect of all n. Order statistics are values: any exact method
    gives these same two numbers."""
    if n < 4 * _SAMPLE:
        return _middle_select(a, n)
    step = n // _SAMPLE
    sample = np.empty(_SAMPLE)
    for i in range(_SAMPLE):
        sample[i] = a[i * step]
    half = _SAMPLE // 2
    reach = 4 * int(np.sqrt(_SAMPLE)) // 2  # ~4 sigmas of the sample's middle rank
    hi = select(sample, _SAMPLE, half + reach)  # then sample[:half + reach] <= hi
    lo = select(sample, half + reach, half - reach)
    k = n // 2
    below, inside = 0, 0
    for i in range(n):
        v = a[i]
        below += v < lo
        spare[inside] = v  # kept (counted) only when inside: j <= i, within spare
        inside += (v >= lo) & (v <= hi)
    # the middle ranks k - 1 (n even) and k must both fall inside the bracket
    first = k - 1 if n % 2 == 0 else k
    if not (below <= first and k < below + inside):
        return _middle_select(a, n)
    upper = select(spare, inside, k - below)
    if n % 2 == 1:
        return upper, upper
    lower = spare[0]
    for i in range(1, k - below):
        lower = max(lower, spare[i])
    return lower, upper


@numba.njit(cache=True, nogil=True, error_model="numpy")
def counted_middle(counts, n, lo_d, hi_d):
    """(n, lower and upper middle value) of n integers counted in counts[lo_d..hi_d]
    (counts[0] holds nothing); the counts are zeroed again."""
    counts[0] = 0
    if n == 0:
        return 0, 0.0, 0.0
    lo_k, hi_k = (n - 1) // 2, n // 2  # 0-based ranks of the two middle values
    lo = hi = -1
    seen = 0
    for v in range(lo_d, hi_d + 1):
        seen += counts[v]
        if lo < 0 and seen > lo_k:
            lo = v
        if seen > hi_k:
            hi = v
            break
    counts[lo_d : hi_d + 1] = 0
    return n, np.float64(lo), np.float64(hi)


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
