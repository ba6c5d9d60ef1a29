"""The covered patches of :func:`kerchief.metrics.area.pinhole_area`'s compiled path
(``_covered_patches`` of the reference): sum(coverage x patch) over the pixels the soft
edge says the cloth covers, a pixel without a patch of its own taking the normalised
Gaussian of the patches around it. tests/metrics/test_area_kernel.py holds it equal to
the reference (1e-9 relative) and to itself whatever box it is handed (bit for bit)."""

from __future__ import annotations

import numba
import numpy as np

from kerchief.metrics.kernel_common import bbox


@numba.njit(cache=True, nogil=True, error_model="numpy")
def covered(coverage, search, tight, pts, n, extent, patch, mean_patch, g, grid):
    """sum(coverage x patch) as ``_covered_patches``, over the raster order of the box that
    holds the coverage (> 0) and the valid pixels; a pixel with coverage but no patch takes
    the normalised Gaussian of the patches around it (else ``mean_patch``). ``search``
    (r0, r1, c0, c1): where coverage may be > 0 (0 outside it), its tight box found first
    when ``tight``. ``extent``: :func:`patches`'. ``grid`` (>= 2 h w) must be all zeros,
    and is left so.

    The sum visits the same pixels in the same order whatever box holds them, and a
    Gaussian's taps reflect only at the image's edges (the box is cut there, else it
    lies 8 px beyond every pixel read), so a loose box gives the same sum bit for bit.
    A pixel's Gaussian is the column sum of 13 row sums (taps in order); the row sums at
    a (row, column) are kept for the pixels that share them (~2.5 per sum on a cloth's
    rim) instead of being summed again for each, in a ring of the 13 rows the current
    row's pixels read (a few tens of kB: an array over the whole box, touched here and
    there, missed the cache on most reads)."""
    h, w = coverage.shape
    s0, s1, t0, t1 = search
    r0, r1, c0, c1 = bbox(coverage[s0:s1, t0:t1]) if tight else (s0 - s0, s1 - s0, t0 - t0, t1 - t0)
    if r1 <= r0 or c1 <= c0:  # no coverage: the valid pixels' box alone
        r0, r1, c0, c1 = h, 0, w, 0
    else:
        r0, r1, c0, c1 = r0 + s0, r1 + s0, c0 + t0, c1 + t0
    r1, c1 = r1 - 1, c1 - 1
    r0, r1 = min(r0, int(pts[0, 0])), max(r1, int(pts[0, n - 1]))
    c0, c1 = min(c0, extent[1]), max(c1, extent[2])
    r0, c0 = max(r0 - 8, 0), max(c0 - 8, 0)
    r1, c1 = min(r1 + 9, h), min(c1 + 9, w)
    bh, bw = r1 - r0, c1 - c0
    # grid is all zeros on entry (allocated so, and cleared below): writing the patches
    # and clearing them after costs 2n stores, not the box's 2 bh bw (a 1.2 MB fill)
    one = np.uint64(1)  # unsigned indices: no negative-index wrap-around code
    for i in range(n):
        at = np.uint64(((int(pts[0, i]) - r0) * bw + int(pts[1, i]) - c0) * 2)
        grid[at] = patch[i]
        grid[at + one] = 1.0
    k = g.size // 2
    total = 0.0
    sums, done = np.empty((g.size, 2 * bw)), np.zeros((g.size, bw), np.bool_)
    for r in range(bh):
        done[(r + k) % g.size] = False  # the ring's slot for row r + k held row r - k - 1
        crow = coverage[r0 + r, c0:c1]
        a, b = 0, bw  # the row's first and last pixel with coverage
        while a < b and not _clip01(crow[a]) > 0:
            a += 1
        while b > a and not _clip01(crow[b - 1]) > 0:
            b -= 1
        base = np.uint64(r * bw * 2)
        # a pixel without coverage adds exactly 0, as skipping it does (the sum is never
        # -0: no patch is)
        for c in range(a, b):
            cov = _clip01(crow[c])
            on = cov > 0
            at = base + np.uint64(2 * c)
            own = grid[at]
            if on and grid[at + one] == 0:
                if k <= r < bh - k and k <= c < bw - k:  # every tap inside: no reflection
                    sv, sw = _around_kept(grid, bw, r, c, g, sums, done)
                else:
                    sv, sw = _around_reflected(grid, bh, bw, r, c, g)
                own = sv / max(sw, 1e-3) if sw > 1e-3 else mean_patch
            total += cov * own if on else 0.0
    for i in range(n):
        at = np.uint64(((int(pts[0, i]) - r0) * bw + int(pts[1, i]) - c0) * 2)
        grid[at] = 0.0
        grid[at + one] = 0.0
    return total


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clip01(x):
    return min(max(np.float64(x), 0.0), 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _around_kept(grid, bw, r, c, g, sums, done):
    """The separable Gaussian's (value, weight) sums at (r, c), every tap inside the grid:
    each row's 13 taps read as one contiguous run of (value, weight) pairs, its two sums
    kept in the ring ``sums`` (slot: the row modulo 13; ``done``) for the next pixel that
    needs them."""
    k = g.size // 2
    sv, sw = 0.0, 0.0
    for a in range(g.size):
        p = r + a - k
        slot = p % g.size
        if not done[slot, c]:
            row = grid[(p * bw + c - k) * 2 : (p * bw + c + k + 1) * 2]
            hv, hw_ = 0.0, 0.0
            for b in range(g.size):
                hv += g[b] * row[2 * b]
                hw_ += g[b] * row[2 * b + 1]
            sums[slot, 2 * c], sums[slot, 2 * c + 1] = hv, hw_
            done[slot, c] = True
        sv += g[a] * sums[slot, 2 * c]
        sw += g[a] * sums[slot, 2 * c + 1]
    return sv, sw


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _around_reflected(grid, bh, bw, r, c, g):
    """As :func:`_around_kept` (nothing kept), reflect-101 at the grid's edges (the
    image's)."""
    k = g.size // 2
    sv, sw = 0.0, 0.0
    for a in range(g.size):
        p = r + a - k
        while p < 0 or p >= bh:
            p = -p if p < 0 else 2 * bh - 2 - p
        hv, hw_ = 0.0, 0.0
        for b in range(g.size):
            q = c + b - k
            while q < 0 or q >= bw:
                q = -q if q < 0 else 2 * bw - 2 - q
            hv += g[b] * grid[(p * bw + q) * 2]
            hw_ += g[b] * grid[(p * bw + q) * 2 + 1]
        sv += g[a] * hv
        sw += g[a] * hw_
    return sv, sw
