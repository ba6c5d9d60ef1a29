"""Soft mask edges against an analytic truth: a disc drawn with exact pixel coverage."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from kerchief.segmentation.soft_edge import edge_coverage


def _disc(radius_px: float, size: int = 160, noise: float = 3.0, seed: int = 0):
    """Colour image of a red disc on a textured beige background, each pixel mixing the two
    by the fraction the disc covers (16 x 16 supersampled), plus Gaussian noise."""
    ss = 16
    y, x = np.mgrid[0 : size * ss, 0 : size * ss]
    c = size / 2 + 0.3
    inside = np.hypot((x + 0.5) / ss - c, (y + 0.5) / ss - c) <= radius_px
    cover = inside.reshape(size, ss, size, ss).mean(axis=(1, 3))
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), 4)
    bg = np.array([150, 140, 125], np.float32) * (1 + 0.5 * tex / tex.std() * 0.1)[..., None]
    fg = np.array([200, 28, 36], np.float32)
    img = cover[..., None] * fg + (1 - cover[..., None]) * bg
    img += rng.normal(0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), cover


@pytest.mark.parametrize("radius_px", [12.0, 30.0, 60.0])
@pytest.mark.parametrize("shift", [-1, 0, 1])  # the segmenter's edge a pixel in or out
def test_coverage_counts_the_disc_whatever_the_binary_edge(radius_px, shift):
    img, cover = _disc(radius_px)
    truth = math.pi * radius_px**2
    mask = cover > 0.5
    k = np.ones((3, 3), np.uint8)
    if shift < 0:
        mask = cv2.erode(mask.astype(np.uint8), k).astype(bool)
    elif shift > 0:
        mask = cv2.dilate(mask.astype(np.uint8), k).astype(bool)
    binary_err = mask.sum() / truth - 1
    soft = edge_coverage(img, mask)
    soft_err = soft.sum() / truth - 1
    assert abs(soft_err) < 0.005 + 0.2 / radius_px, (binary_err, soft_err)
    if shift:  # a one-pixel edge error costs 2/r of the area, the soft count removes it
        assert abs(soft_err) < 0.35 * abs(binary_err)
    assert soft.min() >= 0.0 and soft.max() <= 1.0
    assert (soft[~cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)]
            == 0).all()  # fmt: skip


def test_no_contrast_keeps_the_binary_mask():
    img = np.full((60, 60, 3), 128, np.uint8)
    mask = np.zeros((60, 60), bool)
    mask[20:40, 20:40] = True
    np.testing.assert_array_equal(edge_coverage(img, mask), mask.astype(np.float32))
    assert edge_coverage(img, np.zeros((60, 60), bool)).sum() == 0


@pytest.mark.parametrize("radius_px", [12.0, 60.0])
def test_compiled_path_equals_the_reference(radius_px):
    """The compiled band fractions and the NumPy reference give the same float32 image,
    also where the disc is cut by the image's edge (reflected borders)."""
    disc, cover = _disc(radius_px)
    cut = (np.roll(disc, (70, -70), axis=(0, 1)), np.roll(cover > 0.5, (70, -70), axis=(0, 1)))
    for img, mask in ((disc, cover > 0.5), cut):
        assert mask.any()
        ref = edge_coverage(img, mask, backend="numpy")
        np.testing.assert_array_equal(edge_coverage(img, mask), ref)
        assert ((ref > 0) & (ref < 1)).sum() > 10


def test_float_colour_takes_the_same_path():
    """A float colour image (not 8-bit): the compiled planes hold it in float32, as the
    reference reads it, and the two still agree."""
    disc, cover = _disc(30.0, seed=3)
    img = disc.astype(np.float32) + np.float32(0.25)
    mask = cover > 0.5
    ref = edge_coverage(img, mask, backend="numpy")
    np.testing.assert_array_equal(edge_coverage(img, mask), ref)
    assert ((ref > 0) & (ref < 1)).sum() > 10


def test_the_box_holds_every_covered_pixel():
    """edge_coverage_boxed: the same image as edge_coverage, zero outside its box, with
    or without the mask's box handed in; an empty mask gives an empty box."""
    from kerchief.metrics.kernel_common import bbox
    from kerchief.segmentation.soft_edge import edge_coverage_boxed

    disc, cover = _disc(30.0)
    for mask in (cover > 0.5, np.roll(cover > 0.5, (70, -70), axis=(0, 1))):
        want = edge_coverage(disc, mask, backend="numpy")
        for given in (None, bbox(mask.view(np.uint8))):
            got, (r0, r1, c0, c1) = edge_coverage_boxed(disc, mask, given)
            np.testing.assert_array_equal(got, want)
            inside = np.zeros(mask.shape, bool)
            inside[r0:r1, c0:c1] = True
            assert not got[~inside].any() and got[inside].any()
    empty = np.zeros((40, 40), bool)
    got, box = edge_coverage_boxed(disc[:40, :40], empty)
    assert box == (0, 0, 0, 0) and not got.any()


def _band_words(mask):
    """(band, sure cloth, sure background) as bit-packed rows, by OpenCV's morphology."""
    from kerchief.segmentation import bitmorph
    from kerchief.segmentation import soft_edge as se

    m8 = mask.astype(np.uint8)

    def el(px):
        return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)

    near, far = el(se.BAND_PX), el(se.BAND_PX + se.SURE_PX)
    band = (cv2.dilate(m8, near) > 0) & ~(cv2.erode(m8, near) > 0)
    bg = bitmorph.pack(~(cv2.dilate(m8, far) > 0))
    if mask.shape[1] % 64:  # the complement's bits past the row's end, as the kernel's
        bg[:, -1] |= ~((np.uint64(1) << np.uint64(mask.shape[1] % 64)) - np.uint64(1))
    return bitmorph.pack(band), bitmorph.pack(cv2.erode(m8, far) > 0), bg


@pytest.mark.parametrize("width", [64, 100, 129])  # a whole word, a part word, one bit over
def test_the_kernel_reads_mask_words_up_to_the_row_end(width):
    """band_fractions takes the masks as bit-packed rows: bits past a row's end (the sure
    background's are 1, being a complement) change nothing, and the fractions are the
    NumPy reference's on a box of any width."""
    from kerchief.metrics.gauss_kernel import gaussian_taps
    from kerchief.segmentation import soft_edge as se
    from kerchief.segmentation.soft_edge_kernel import CHANNELS, band_fractions

    disc, cover = _disc(30.0, size=160)
    img, mask = (
        np.ascontiguousarray(disc[20:120, 10 : 10 + width]),
        cover[20:120, 10 : 10 + width] > 0.5,
    )
    band, fg, bg = _band_words(mask)
    if width % 64:  # the complement's tail bits are set
        assert (bg[:, -1] >> np.uint64(63)).all()
    outs = []
    for tail in (False, True):  # the tails as they come, then every bit past the end flipped
        words = [x.copy() for x in (band, fg, bg)]
        if tail and width % 64:
            past = ~((np.uint64(1) << np.uint64(width % 64)) - np.uint64(1))
            for x in words:
                x[:, -1] ^= past
        out = mask.astype(np.float32)
        h, w = mask.shape
        planes, acc = np.empty((h, w * CHANNELS), np.uint8), np.empty(2 * w * CHANNELS)
        band_fractions(img, se._NO_RGBA, *words, gaussian_taps(se.COLOUR_SIGMA_PX),
                       se.MIN_CONTRAST, out, planes, acc)  # fmt: skip
        outs.append(out)
    ref = se._coverage_numpy(img, mask, (slice(0, mask.shape[0]), slice(0, mask.shape[1])))
    np.testing.assert_array_equal(outs[0], ref)
    np.testing.assert_array_equal(outs[1], ref)
    assert ((ref > 0) & (ref < 1)).sum() > 10


def _masks(size: int = 160):
    """Masks the band's reach handles differently: a ring (a hole), a disc cut by each image
    edge and corner, a whole-image mask, single pixels and a 3 x 3 square, a thin line."""
    yy, xx = np.mgrid[:size, :size]
    r = np.hypot(yy - 80.3, xx - 79.6)
    out = {"ring": (r < 50) & (r > 22), "full": np.ones((size, size), bool)}
    for name, (cy, cx) in {"top": (5, 80), "left": (80, 3), "corner": (2, size - 3),
                           "bottom_right": (size - 4, size - 6)}.items():  # fmt: skip
        out[name] = np.hypot(yy - cy, xx - cx) < 30
    out["pixel"] = np.zeros((size, size), bool)
    out["pixel"][0, 0] = out["pixel"][90, 40] = True
    out["square3"] = np.zeros((size, size), bool)
    out["square3"][70:73, 100:103] = True
    out["line"] = np.zeros((size, size), bool)
    out["line"][40:120, 60] = True
    return out


@pytest.mark.parametrize("name", sorted(_masks()))
def test_edge_cases_equal_the_reference(name):
    """Holes, masks at the image's edges and corners (reflected taps), the whole image,
    masks smaller than the band: the compiled path gives the reference's image, for 8-bit
    and float colour and strided views alike, and it is 0 outside its box."""
    from kerchief.segmentation.soft_edge import edge_coverage_boxed

    disc, _ = _disc(40.0, seed=7)
    mask = _masks()[name]
    strided = np.repeat(disc, 2, axis=1)[:, ::2]  # a view, not contiguous
    for img in (disc, disc.astype(np.float32) + np.float32(0.5), disc[:, :, ::-1], strided):
        ref = edge_coverage(img, mask, backend="numpy")
        np.testing.assert_array_equal(edge_coverage(img, mask), ref)
        got, (r0, r1, c0, c1) = edge_coverage_boxed(img, mask)
        np.testing.assert_array_equal(got, ref)
        outside = np.ones(mask.shape, bool)
        outside[r0:r1, c0:c1] = False
        assert not got[outside].any()


def test_the_threads_image_is_cleared_between_calls():
    """edge_coverage_boxed reuses one image per thread: each call's result is the
    reference's, whatever the last call's box or image size, and edge_coverage's is a
    copy the next call leaves alone."""
    from kerchief.segmentation.soft_edge import edge_coverage_boxed

    disc, cover = _disc(60.0)
    masks = _masks()
    small = np.ascontiguousarray(disc[:100, :120])
    kept = edge_coverage(disc, cover > 0.5)
    want = kept.copy()
    for img, mask in ((disc, cover > 0.5), (disc, masks["square3"]), (disc, masks["ring"]),
                      (small, masks["top"][:100, :120]), (disc, masks["corner"]),
                      (disc, np.zeros(cover.shape, bool)), (disc, masks["pixel"])):  # fmt: skip
        got, _ = edge_coverage_boxed(img, mask)
        np.testing.assert_array_equal(got, edge_coverage(img, mask, backend="numpy"))
    np.testing.assert_array_equal(kept, want)
