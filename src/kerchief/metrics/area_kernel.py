"""The compiled path of :func:`kerchief.metrics.area.pinhole_area` (per-pixel form).

The NumPy reference (``backend="numpy"``) makes ~40 passes over the mask's pixels and
blurs two grids with OpenCV; here the same arithmetic runs in two compiled calls (NumPy's
``lstsq`` of the fit's 6x6 between them, as in the reference) over the mask's bounding box
only, into buffers a thread keeps between frames:

1. :func:`_prepare`: one pass over the mask's box: each mask pixel's depth converted as
   ``depth_to_m`` converts it, the valid ones' (row, col, z) stored in raster order (the
   order of ``np.nonzero``) with each box row's end, the 27 sums of the quadratic fit's
   normal equations in a second, contiguous pass;
2. :func:`_finish`: the fit's residuals, their median and the inverse depth's (from the
   depth's two middle values: 1/z is monotone), the kept pixels scattered into the
   (value, weight) grid, its separable Gaussian (OpenCV's kernel and its reflect-101
   border) where the cloth is, the gradient and each pixel's patch; their mean (NumPy's
   pairwise sum); the covered patches (:mod:`kerchief.metrics.covered_kernel`).

tests/metrics/test_area_kernel.py holds it equal to the reference (1e-9 relative); the
figures are the same bit for bit as the previous version's (the sums in the same order).
"""

from __future__ import annotations

import numba
import numpy as np

from kerchief.metrics.covered_kernel import covered
from kerchief.metrics.gauss_kernel import blur_cols, blur_rows, gaussian_taps
from kerchief.metrics.kernel_common import (
    bbox,
    counted_middle,
    middle,
    pairwise_sum,
    thread_buffer,
)

# monomials 1, u, v, u^2, uv, v^2: where fit_sums keeps the sum of the product of two
# (20: the count)
_NORMAL_AT = np.array([[20, 0, 1, 2, 3, 4], [0, 2, 3, 5, 6, 7], [1, 3, 4, 6, 7, 8],
                       [2, 5, 6, 9, 10, 11], [3, 6, 7, 10, 11, 12], [4, 7, 8, 11, 12, 13]])  # fmt: skip


@numba.njit(cache=True, nogil=True, error_model="numpy")
def gather(mask, depth, scaled, scale32, r0, r1, c0, c1, pts, row_end, counted, counts):
    """Mask pixels of the box [r0, r1) x [c0, c1) with valid depth -> pts[0..2, :n] (row,
    col, z in m, float64 of the float32 ``depth_to_m`` gives), row_end[q] the count of them
    through box row r0 + q. Returns (mask_px, n, zlo, zhi): with ``counted`` (depth of at
    most 16 bits) the two middle values of those z, from the depth units counted in
    ``counts`` (4, 65536) int64, zero and left zero (four histograms in turn: equal
    neighbours do not wait on each other's increment); the conversion is monotone, so they
    are the middle z; else NaN (found by the caller).
    """
    mask_px, n, lo_d, hi_d = 0, 0, 65536, 0
    # unsigned indices: no negative-index wrap-around code in the loop
    one, three = np.uint64(1), np.uint64(3)
    un = np.uint64(0)
    for r in range(np.uint64(r0), np.uint64(r1)):
        m_row, d_row = mask[r], depth[r]
        for c in range(np.uint64(c0), np.uint64(c1)):
            if m_row[c]:
                mask_px += 1
                raw = d_row[c]
                v = np.float32(raw)
                if scaled:
                    v = v * scale32
                if np.isfinite(v) and v > 0:
                    pts[0, un] = np.float64(r)
                    pts[1, un] = np.float64(c)
                    pts[2, un] = np.float64(v)
                    un += one
                    if counted:
                        d = np.int64(raw)
                        counts[c & three, d] += 1
                        lo_d, hi_d = min(lo_d, d), max(hi_d, d)
        row_end[r - np.uint64(r0)] = un
    n = np.int64(un)
    if not counted:
        return mask_px, n, np.nan, np.nan
    if n == 0:
        return mask_px, n, np.nan, np.nan
    for q in range(1, 4):
        for v in range(lo_d, hi_d + 1):
            counts[0, v] += counts[q, v]
            counts[q, v] = 0
    _, lo, hi = counted_middle(counts[0], n, lo_d, hi_d)
    zlo, zhi = np.float32(lo), np.float32(hi)
    if scaled:
        zlo, zhi = zlo * scale32, zhi * scale32
    return mask_px, n, np.float64(zlo), np.float64(zhi)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def col_extent(pts, row_end, rows):
    """(first, last) column of the valid pixels: each box row's first and last one (raster
    order), not a pass over all of them."""
    cmin, cmax, start = 1 << 30, -1, 0
    for q in range(rows):
        end = row_end[q]
        if end > start:
            cmin, cmax = min(cmin, int(pts[1, start])), max(cmax, int(pts[1, end - 1]))
        start = end
    return cmin, cmax


# reassoc: the 20 sums may be reordered (packed lanes); they agree with the reference to 1e-13
@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc"})
def fit_sums(pts, n, cx, cy, s, inv, normal, rhs):
    """inv[:n] = 1/z; the normal equations of the quadratic fit of 1/z in (u, v) / s (the
    20 distinct sums of monomial products, 6 of 1/z times a monomial)."""
    # scalar accumulators (registers), not an array: the loop packs
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = s11 = s12 = s13 = 0.0
    y0 = y1 = y2 = y3 = y4 = y5 = 0.0
    for i in range(n):
        y = 1.0 / pts[2, i]
        inv[i] = y
        u = (pts[1, i] - cx) / s
        v = (pts[0, i] - cy) / s
        uu, uv, vv = u * u, u * v, v * v
        s0 += u
        s1 += v
        s2 += uu
        s3 += uv
        s4 += vv
        s5 += uu * u
        s6 += uu * v
        s7 += u * vv
        s8 += vv * v
        s9 += uu * uu
        s10 += uu * uv
        s11 += uu * vv
        s12 += uv * vv
        s13 += vv * vv
        y0 += y
        y1 += y * u
        y2 += y * v
        y3 += y * uu
        y4 += y * uv
        y5 += y * vv
    acc = np.array((s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12, s13,
                    y0, y1, y2, y3, y4, y5, 0.0))  # fmt: skip
    acc[20] = n
    for i in range(6):
        for j in range(6):
            normal[i, j] = acc[_NORMAL_AT[i, j]]
        rhs[i] = acc[14 + i]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def patches(pts, n, row_end, extent, inv, fit_coef, cx, cy, s, flying_rel, min_fit, g, patch,
            work, keep, grid, tmp, zlo, zhi):  # fmt: skip
    """Each valid pixel's projected patch (``_projected_z2``) into patch[:n]; 1 if the fit
    ran, 0 for the plain Z^2. ``row_end``: :func:`gather`'s, ``extent`` (box rows, first
    and last valid column); ``work``, ``keep`` (>= n) scratch; grid, tmp >= 2 x grid px;
    zlo, zhi the two middle depths (the median's, found once by the caller).
    Until the patches are written, patch[i] holds the fit at pixel i."""
    if n < min_fit:
        _plain(pts, n, patch)
        return 0
    a0, a1, a2 = fit_coef[0], fit_coef[1], fit_coef[2]
    a3, a4, a5 = fit_coef[3], fit_coef[4], fit_coef[5]
    for i in range(n):  # the fit into patch (until the patches replace it), |residual|
        u = (pts[1, i] - cx) / s
        v = (pts[0, i] - cy) / s
        fit = a0 + a1 * u + a2 * v + a3 * (u * u) + a4 * (u * v) + a5 * (v * v)
        patch[i] = fit
        work[i] = abs(inv[i] - fit)
    lo, hi = middle(work, n, tmp)  # tmp: free until the blur
    med_res = hi if lo == hi else (lo + hi) / 2.0
    # 1/z reverses the order: the depth's middle values are 1/z's
    med_inv = 1.0 / zhi if n % 2 == 1 else (1.0 / zhi + 1.0 / zlo) / 2.0
    sigma = max(1.4826 * med_res, flying_rel / 3 * med_inv)
    rows, cmin, cmax = extent
    gr0, gc0 = int(pts[0, 0]) - 3, cmin - 3
    gh, gw = int(pts[0, n - 1]) - gr0 + 4, cmax - gc0 + 4
    lo, hi = _row_spans(pts, row_end, rows, gr0, gc0, gh, gw)
    # the row pass reads a row within 2k px of its valid pixels only: 0 there, the rest
    # of the grid as the last frame left it
    reach = g.size - 1
    for r in range(gh):
        if lo[r] < hi[r]:
            a, b = max(0, lo[r] - reach) * 2, min(gw, hi[r] + reach) * 2
            grid[r * gw * 2 + a : r * gw * 2 + b] = 0.0
    kept, limit = 0, 3.0 * sigma
    for i in range(n):  # branch-free: each pixel's place is written once (the grid is 0)
        k_i = abs(inv[i] - patch[i]) <= limit
        keep[i] = k_i
        at = np.uint64(((int(pts[0, i]) - gr0) * gw + int(pts[1, i]) - gc0) * 2)
        grid[at] = inv[i] if k_i else 0.0
        grid[at + np.uint64(1)] = 1.0 if k_i else 0.0
        kept += k_i
    if kept < min_fit:
        _plain(pts, n, patch)
        return 0
    g2, t2 = grid[: gh * gw * 2].reshape(gh, gw * 2), tmp[: gh * gw * 2].reshape(gh, gw * 2)
    # the Gaussian only where the cloth is: each grid row's valid pixels span [lo, hi)
    # (its input is 0 elsewhere); read below at valid pixels and their 4 neighbours only
    need_lo, need_hi = np.full(gh, gw, np.int64), np.zeros(gh, np.int64)
    for r in range(gh):
        for q in range(max(0, r - 1), min(gh, r + 2)):
            if lo[q] < hi[q]:
                need_lo[r] = min(need_lo[r], max(0, lo[q] - 1))
                need_hi[r] = max(need_hi[r], min(gw, hi[q] + 1))
    blur_rows(g2, t2, 2, g, lo, hi)
    blur_cols(t2, g2, 2, g, need_lo, need_hi)
    # the normalised value once per grid pixel read below, a row's run at a time (packed
    # divisions), into tmp (free now): ~5 scalar divisions a valid pixel before
    smooth = tmp[: gh * gw]
    for r in range(gh):
        _smooth_run(grid, smooth, r * gw + need_lo[r], r * gw + need_hi[r])
    _final_patches(pts, n, keep, grid, smooth, gr0, gc0, gw, cx, cy, patch)
    return 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_spans(pts, row_end, rows, gr0, gc0, gh, gw):
    """(lo, hi): each grid row's valid pixels span grid columns [lo, hi) (lo >= hi: none),
    from each box row's first and last valid pixel (raster order)."""
    lo, hi = np.full(gh, gw, np.int64), np.zeros(gh, np.int64)
    start = 0
    for q in range(rows):
        end = row_end[q]
        if end > start:
            at = np.uint64(int(pts[0, start]) - gr0)
            lo[at], hi[at] = int(pts[1, start]) - gc0, int(pts[1, end - 1]) - gc0 + 1
        start = end
    return lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _final_patches(pts, n, keep, grid, smooth, gr0, gc0, gw, cx, cy, patch):
    """patch[i] = z z (1 - z radial) for each valid pixel (patch holds the fit until then):
    the support tests and the gradient by selects (computed for every pixel, kept where
    they apply: the same numbers as branches give; every read lies inside the grid, at
    most one pixel from a valid one)."""
    one, two, three, ugw = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(gw)
    for i in range(n):
        # unsigned indices (no negative-index wrap-around code): every one is >= 0
        at = np.uint64((np.int64(pts[0, i]) - gr0) * gw + np.int64(pts[1, i]) - gc0)
        sup = grid[two * at + one] > 0.05
        ok = sup & (grid[two * at - one] > 0.05) & (grid[two * at + three] > 0.05)
        ok = ok & (grid[two * (at - ugw) + one] > 0.05) & (grid[two * (at + ugw) + one] > 0.05)
        gu = (smooth[at + one] - smooth[at - one]) / 2.0
        gv = (smooth[at + ugw] - smooth[at - ugw]) / 2.0
        radial = (pts[1, i] - cx) * gu + (pts[0, i] - cy) * gv
        radial = radial if ok else 0.0
        z = pts[2, i]
        if not keep[i]:  # a flying pixel: the cloth's depth around it (rare: a branch)
            z = 1.0 / max(smooth[at] if sup else patch[i], 1e-6)
        patch[i] = z * z * (1.0 - z * radial)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _plain(pts, n, patch):
    """The patch at the pixel's own depth, Z^2 (too few pixels for the fit)."""
    for i in range(n):
        patch[i] = pts[2, i] * pts[2, i]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _smooth_run(grid, smooth, a, b):
    """smooth[j] = value / weight of the blurred (value, weight) grid for j in [a, b), 0
    where the weight is ~0 (a select, so the loop packs)."""
    src, dst = grid[2 * a : 2 * b], smooth[a:b]
    for j in range(b - a):
        sw = src[2 * j + 1]
        has = sw > 1e-6  # then max(sw, 1e-6) is sw itself
        v = src[2 * j] / (sw if has else 1.0)
        dst[j] = v if has else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _prepare(mask, depth, scaled, scale32, box, pts, row_end, counted, counts, work, cx, cy,
             min_fit, inv, normal, rhs):  # fmt: skip
    """:func:`gather`, the median depth's middle values, the valid pixels' columns and, with
    enough of them, the fit's normal equations: (mask_px, n, zlo, zhi, s, extent)."""
    r0, r1, c0, c1 = box
    mask_px, n, zlo, zhi = gather(mask, depth, scaled, scale32, r0, r1, c0, c1, pts, row_end,
                                  counted, counts)  # fmt: skip
    extent = (r1 - r0, 0, 0)
    if n == 0:
        return mask_px, n, zlo, zhi, 1.0, extent
    if not counted:
        for i in range(n):
            work[i] = pts[2, i]
        zlo, zhi = middle(work, n, inv)  # inv: free until fit_sums
    cmin, cmax = col_extent(pts, row_end, r1 - r0)
    extent = (r1 - r0, cmin, cmax)
    # the valid pixels' extremes scale (u, v) to about [-1, 1], as the reference
    du = max(abs(np.float64(cmin) - cx), abs(np.float64(cmax) - cx))
    dv = max(abs(pts[0, 0] - cy), abs(pts[0, n - 1] - cy))
    s = max(max(du, dv), 1.0)
    if n >= min_fit:
        fit_sums(pts, n, cx, cy, s, inv, normal, rhs)
    return mask_px, n, zlo, zhi, s, extent


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _finish(pts, n, row_end, extent, inv, coef, cx, cy, s, flying_rel, min_fit, g, patch, work,
            keep, grid, tmp, zlo, zhi, coverage, search, tight, cgrid):  # fmt: skip
    """The patches, their mean and, with ``coverage``, sum(coverage x patch) (else NaN)."""
    if n >= min_fit:
        patches(pts, n, row_end, extent, inv, coef, cx, cy, s, flying_rel, min_fit, g, patch,
                work, keep, grid, tmp, zlo, zhi)  # fmt: skip
    else:
        _plain(pts, n, patch)
    mean_patch = (0.0 + pairwise_sum(patch, n)) / n
    if coverage is None:
        return mean_patch, np.nan
    weighted = covered(coverage, search, tight, pts, n, extent, patch, mean_patch, g, cgrid)
    return mean_patch, weighted


def per_pixel(
    mask, depth, depth_scale, cx, cy, coverage, *, min_fit, flying_rel, sigma_px,
    mask_box=None, coverage_box=None,
):  # fmt: skip
    """(mask_px, valid_px, median z in m, mean patch, sum(coverage x patch) or None), the
    patches in m^2 times fx fy; the reference's figures (``pinhole_area``'s numpy path).
    ``mask_box``: the mask's bbox when known; ``coverage_box``: where coverage may be > 0.
    Two compiled calls (NumPy's ``lstsq`` of the fit's 6x6 between them) and the thread's
    scratch buffers."""
    if depth.dtype == np.bool_:
        depth = depth.view(np.uint8)
    scaled = bool(np.issubdtype(depth.dtype, np.integer))
    box = bbox(mask.view(np.uint8)) if mask_box is None else tuple(int(v) for v in mask_box)
    r0, r1, c0, c1 = box
    box_px = max((r1 - r0) * (c1 - c0), 1)  # at most this many valid pixels
    pts = thread_buffer("pts", 3 * box_px, np.float64)[: 3 * box_px].reshape(3, box_px)
    row_end = thread_buffer("row_end", r1 - r0, np.int64)
    counted = depth.dtype in (np.uint8, np.uint16)
    counts = thread_buffer("counts", 4 * 65536 if counted else 4, np.int64, zero=True)
    counts = counts[: counts.size // 4 * 4].reshape(4, -1)
    inv, work = thread_buffer("inv", box_px, np.float64), thread_buffer("work", box_px, np.float64)
    normal, rhs = np.empty((6, 6)), np.empty(6)
    mask_px, n, zlo, zhi, s, extent = _prepare(
        mask, depth, scaled, np.float32(depth_scale), box, pts, row_end, counted, counts, work,
        cx, cy, min_fit, inv, normal, rhs,
    )  # fmt: skip
    if n == 0:
        return mask_px, 0, float("nan"), float("nan"), None
    median_m = float(zhi if n % 2 == 1 else (zlo + zhi) / 2.0)
    coef = np.linalg.lstsq(normal, rhs, rcond=None)[0] if n >= min_fit else rhs
    gh, gw = int(pts[0, n - 1] - pts[0, 0]) + 7, extent[2] - extent[1] + 7
    grid = thread_buffer("grid", 2 * gh * gw, np.float64)
    tmp = thread_buffer("tmp", 2 * gh * gw, np.float64)
    keep, patch = thread_buffer("keep", n, np.bool_), thread_buffer("patch", n, np.float64)
    h, w = mask.shape
    cover = (None, (0, h, 0, w), True)
    if coverage is not None:
        search = (0, h, 0, w) if coverage_box is None else tuple(int(v) for v in coverage_box)
        cover = (coverage, search, coverage_box is None)
    mean_patch, weighted = _finish(
        pts, n, row_end, extent, inv, coef, cx, cy, s, flying_rel, min_fit,
        gaussian_taps(sigma_px), patch, work, keep, grid, tmp, zlo, zhi, *cover,
        thread_buffer("cgrid", 2 * h * w, np.float64, zero=True),  # covered keeps it zero
    )  # fmt: skip
    return mask_px, n, median_m, mean_patch, None if coverage is None else float(weighted)
