"""The colour models' learning: what the compiled pieces gather equals NumPy's, and the
statistics are the class's own (analytic truth: exact means and covariances).

The cloth and background classes of a learning frame are the mask eroded and the outside
of the mask dilated (9 px ellipse); the Gaussians add integer sums over every pixel of a
class, counted as at most 20 000 pixels; the mixtures are fitted to a systematic sample.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from kerchief.segmentation import colour
from kerchief.segmentation.colour import ColourModel, class_sample, class_sums
from kerchief.segmentation.frame_pass import FramePass
from kerchief.segmentation.track_kernel import CLASS_SUMS_MAX_WIDTH

FAST, REF = FramePass(5, 64, "numba"), FramePass(5, 64, "numpy")


def _scene(rng, h, w):
    """Random colours and a blob mask (holes, thin parts) of an (h, w) frame."""
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    noise = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (5, 5), 0)
    return color, noise < np.median(noise)


@pytest.mark.parametrize("shape", [(1, 1), (3, 63), (17, 64), (40, 129), (480, 640)])
def test_class_sums_are_the_classes_exact_moments(shape):
    rng = np.random.default_rng(shape[1])
    color, mask = _scene(rng, *shape)
    cloth, background = FAST.learning_split(mask)
    fast = class_sums(color, cloth, background, "numba")
    assert np.array_equal(fast, class_sums(color, cloth, background, "numpy"))
    for row, where in zip(fast, (cloth, background), strict=True):
        x = color[where].astype(np.float64)
        assert row[0] == x.shape[0]
        assert np.array_equal(row[1:4], x.sum(axis=0))
        assert np.array_equal(row[4:], (x.T @ x)[np.triu_indices(3)])


def test_class_sums_of_a_frame_wider_than_one_kernel_call():
    """int32 row sums hold CLASS_SUMS_MAX_WIDTH white pixels; wider rows go in pieces."""
    w = CLASS_SUMS_MAX_WIDTH + 100
    color = np.full((2, w, 3), 255, np.uint8)
    every = np.ones((2, w), bool)
    sums = class_sums(color, every, ~every, "numba")
    assert sums[0, 0] == 2 * w and sums[0, 4] == 2 * w * 255**2 and not sums[1].any()


def test_the_learning_split_equals_opencv():
    rng = np.random.default_rng(1)
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    for h, w in [(5, 7), (30, 64), (60, 191), (480, 640)]:
        _, mask = _scene(rng, h, w)
        m8 = mask.astype(np.uint8)
        for fp in (FAST, REF):
            cloth, background = fp.learning_split(mask)
            assert np.array_equal(cloth, cv2.erode(m8, element) > 0)
            assert np.array_equal(background, cv2.dilate(m8, element) == 0)


def test_the_gaussians_count_a_large_class_as_20000_pixels_with_its_exact_moments():
    """Two flat-noise classes far larger than the cap: each Gaussian's mean and covariance
    are the class's own (what a random draw estimates), its weight 20 000 pixels."""
    rng = np.random.default_rng(2)
    h, w = 480, 640
    mask = np.zeros((h, w), bool)
    mask[100:400, 100:500] = True
    color = np.clip(rng.normal(60, 12, (h, w, 3)), 0, 255).astype(np.uint8)
    color[mask] = np.clip(rng.normal((200, 120, 40), 9, (mask.sum(), 3)), 0, 255)
    model = ColourModel(shading_spread=0.0)
    model.learn(color, mask, ~mask, seed=0)
    for gauss, where in ((model.cloth, mask), (model.background, ~mask)):
        x = color[where].astype(np.float64)
        mean, cov = gauss.mean_cov()
        assert gauss.n == 20_000
        np.testing.assert_allclose(mean, x.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(cov, np.cov(x, rowvar=False, bias=True) + 16 * np.eye(3),
                                   rtol=1e-9)  # fmt: skip
    assert model.classify(color)[mask].mean() > 0.99 and model.classify(color)[~mask].mean() < 0.01


def test_the_linear_table_is_the_difference_of_the_two_log_densities():
    """With one covariance, x.v - o is log N(x; mean_f) - log N(x; mean_b) (the reference
    formula, by einsum), cell for cell of the 32^3 grid."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        a = rng.normal(size=(3, 3))
        cov = a @ a.T * rng.uniform(10, 3000) + np.eye(3) * 16
        mean_f, mean_b = rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)
        inv = np.linalg.inv(cov)
        df, db = colour._GRID - mean_f, colour._GRID - mean_b
        llr = -0.5 * (np.einsum("ij,jk,ik->i", df, inv, df) - np.einsum("ij,jk,ik->i", db, inv, db))
        table = colour._linear_table(mean_f, mean_b, cov)
        sure = np.abs(llr) > 1e-6 * (1 + np.abs(llr).max())  # rounding decides the rest
        assert np.array_equal(table[sure], llr[sure] > 0) and sure.mean() > 0.999


def test_the_systematic_sample_spreads_over_the_class():
    rng = np.random.default_rng(4)
    color, mask = _scene(rng, 240, 320)
    pixels = color[mask]
    for n in (1, 100, 5000, pixels.shape[0] - 1):
        fast = class_sample(color, mask, n, np.random.default_rng(7), "numba")
        ref = class_sample(color, mask, n, np.random.default_rng(7), "numpy")
        assert np.array_equal(fast, ref) and fast.shape == (n, 3)
    # red runs down the rows, green across the columns: a sample that covers the whole
    # class reproduces their means to a fraction of a level (a draw of 5000: ~1 level)
    h, w = mask.shape
    color[..., 0] = (np.arange(h) * 255 // (h - 1))[:, None]
    color[..., 1] = (np.arange(w) * 255 // (w - 1))[None, :]
    sample = class_sample(color, mask, 5000, np.random.default_rng(8))
    np.testing.assert_allclose(sample[:, :2].mean(axis=0), color[mask][:, :2].mean(axis=0),
                               atol=0.3)  # fmt: skip
    pixels = color[mask]
    assert np.array_equal(class_sample(color, mask, pixels.shape[0] + 5, rng), pixels)
