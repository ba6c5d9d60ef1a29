"""The compiled separable Gaussian's row pass against OpenCV's, on rows whose pixels span
only part of the row (the area's grid): near an end (reflected), far from both, empty."""

from __future__ import annotations

import cv2
import numpy as np

from kerchief.metrics.gauss_kernel import blur_rows, gaussian_taps


def test_row_pass_equals_opencv_where_the_rows_are_partly_empty():
    rng = np.random.default_rng(4)
    g = gaussian_taps(2.0)
    h, w, ch = 40, 90, 2
    lo = rng.integers(0, w - 1, h)
    lo[:6] = (0, 1, 5, 12, 13, 40)  # within 2k of the left end, and beyond it
    hi = np.minimum(w, lo + rng.integers(1, 40, h))
    hi[6:10] = (w, w - 1, w - 12, w - 13)  # the same at the right end
    lo[6:10] = (60, 70, 50, 40)
    lo[10], hi[10] = 30, 30  # an empty row
    src = np.zeros((h, w, ch))
    for r in range(h):
        src[r, lo[r] : hi[r]] = rng.random((hi[r] - lo[r], ch))
    want = cv2.sepFilter2D(src, cv2.CV_64F, g, np.array([1.0]), borderType=cv2.BORDER_REFLECT_101)
    out = np.full((h, w * ch), np.nan)
    blur_rows(src.reshape(h, w * ch), out, ch, g, lo.astype(np.int64), hi.astype(np.int64))
    np.testing.assert_allclose(out.reshape(h, w, ch), want, rtol=1e-12, atol=1e-15)
    k = g.size // 2
    for r in range(h):  # exactly 0 beyond the taps' reach (reflections included)
        got = out.reshape(h, w, ch)[r]
        if lo[r] >= hi[r]:
            assert not got.any()
            continue
        if lo[r] >= 2 * k:
            assert not got[: lo[r] - k].any()
        if hi[r] <= w - 2 * k:
            assert not got[hi[r] + k :].any()


def test_column_pass_equals_opencv_within_its_ranges_and_leaves_the_rest():
    """blur_cols computes row r at pixels [lo, hi) only, with the top and bottom rows'
    taps reflected, and writes nothing else of its output (the area reads nothing there:
    the last frame's values may stay)."""
    from kerchief.metrics.gauss_kernel import blur_cols

    rng = np.random.default_rng(7)
    g = gaussian_taps(2.0)
    h, w, ch = 30, 50, 2
    src = rng.random((h, w, ch))
    want = cv2.sepFilter2D(src, cv2.CV_64F, np.array([1.0]), g, borderType=cv2.BORDER_REFLECT_101)
    lo = rng.integers(0, w - 1, h)
    hi = np.minimum(w, lo + rng.integers(1, 30, h))
    lo[:3], hi[:3] = (0, 20, 25), (w, 21, 25)  # a whole row, one pixel, none
    out = np.full((h, w * ch), -7.0)
    blur_cols(src.reshape(h, w * ch), out, ch, g, lo.astype(np.int64), hi.astype(np.int64))
    got = out.reshape(h, w, ch)
    for r in range(h):
        np.testing.assert_allclose(got[r, lo[r] : hi[r]], want[r, lo[r] : hi[r]], rtol=1e-12)
        assert (got[r, : lo[r]] == -7.0).all() and (got[r, max(lo[r], hi[r]) :] == -7.0).all()
