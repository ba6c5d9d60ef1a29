"""Small compiled helpers the measuring and segmenting kernels share: a thread's grow-only
scratch arrays, the box of a mask, an in-place quickselect for medians, the middle of
counted integers and NumPy's own float64 sum."""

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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def pairwise_sum(a, n):
    """sum(a[:n]) as NumPy's float64 add.reduce sums it (halves split at a multiple of 8
    down to blocks of at most 128, each in eight interleaved sums): the number ``np.mean``
    gives, bit for bit. The halving runs on an explicit stack (a cached recursive Numba
    function crashes when it is loaded back)."""
    lo_at, n_at = np.empty(64, np.int64), np.empty(64, np.int64)
    left, has_left = np.empty(64), np.zeros(64, np.bool_)
    lo_at[0], n_at[0], top = 0, n, 0
    while True:
        lo, m = lo_at[top], n_at[top]
        if m > 128:  # descend into the left half
            half = m // 2
            half -= half % 8
            top += 1
            lo_at[top], n_at[top], has_left[top] = lo, half, False
            continue
        v = _block_sum(a, lo, m)
        while True:  # hand the value up: a left half waits for its right one
            if top == 0:
                return v
            top -= 1
            if not has_left[top]:
                left[top], has_left[top] = v, True
                half = n_at[top] // 2
                half -= half % 8
                lo, m = lo_at[top] + half, n_at[top] - half
                top += 1
                lo_at[top], n_at[top], has_left[top] = lo, m, False
                break
            v = left[top] + v


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _block_sum(a, lo, n):
    """NumPy's pairwise sum of one block (n <= 128)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = lo + 8
    end = lo + n - n % 8
    while i < end:
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < lo + n:
        res += a[i]
        i += 1
    return res
