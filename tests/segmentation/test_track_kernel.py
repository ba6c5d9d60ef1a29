"""The classical tracker's compiled per-frame pass equals its NumPy/OpenCV reference.

Each compiled piece against what it replaces (``cv2.inRange`` and the precise distance
transform, ``cv2.morphologyEx``, ``cv2.connectedComponentsWithStats`` with its region
numbering, ``np.median``), then whole tracks, frame by frame and bit for bit: the star
scene (depth, a distractor behind the band), a twin session, librealsense's real D435
frame and real cloth photographs tracked on colour alone (skipped when absent).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cloth_samples import reference
from kerchief.segmentation import parse_box
from kerchief.segmentation.classical import ClassicalConfig, ClassicalTracker
from kerchief.segmentation.frame_pass import FramePass
from kerchief.segmentation.synthetic import StarScene
from kerchief.types import Frame
from machine_code import needs_avx

FAST, REF = FramePass(5, 64, "numba"), FramePass(5, 64, "numpy")


def _blobs(rng, h, w, density):
    """A random 0/1 image with blobs of several sizes (speckle, holes, thin parts)."""
    noise = rng.random((h, w)).astype(np.float32)
    k = int(rng.integers(1, 4)) * 2 + 1
    return (cv2.GaussianBlur(noise, (k, k), 0) < density).astype(np.uint8)


@pytest.mark.parametrize("morph_px", [1, 2, 3, 4, 5, 6, 7, 9])
def test_closing_and_opening_equal_opencv(morph_px):
    rng = np.random.default_rng(morph_px)
    fast, ref = FramePass(morph_px, 64, "numba"), FramePass(morph_px, 64, "numpy")
    # widths around the 64-pixel words, heights down to one row
    for h, w in [(1, 1), (3, 63), (7, 64), (20, 65), (31, 128), (64, 129), (240, 317)]:
        for density in (0.2, 0.5, 0.8):
            m = _blobs(rng, h, w, density)
            assert np.array_equal(fast.clean(m), ref.clean(m)), (h, w, density)


@pytest.mark.parametrize("size", [3, 5, 11, 13])
def test_bit_packed_dilation_and_erosion_equal_opencv(size):
    """The soft edge's band and sure masks (5 and 11 px ellipses) and other sizes."""
    from kerchief.segmentation import bitmorph

    rng = np.random.default_rng(size)
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    for h, w in [(2, 5), (17, 64), (50, 191), (260, 257)]:
        m = _blobs(rng, h, w, 0.5)
        words = bitmorph.pack(m)
        for erosion, ref in ((False, cv2.dilate(m, element)), (True, cv2.erode(m, element))):
            got = bitmorph.unpack(bitmorph.morph(words, w, bitmorph.ellipse(size), erosion), w)
            assert np.array_equal(got, ref), (h, w, erosion)


@pytest.mark.parametrize("seed", range(6))
def test_region_picking_equals_opencv_labels(seed):
    """The same regions kept, the same centroid and reach, including the ties that only
    OpenCV's region numbering breaks (many equal squares: the "largest" is the first)."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(40, 200)), int(rng.integers(40, 300))
    for density in (0.3, 0.5, 0.7):
        m = _blobs(rng, h, w, density)
        prev = _blobs(rng, h, w, 0.5).astype(bool)
        offset = (int(rng.integers(0, 50)), int(rng.integers(0, 50)))
        reach = float(rng.uniform(5, 80))
        shape = (float(rng.uniform(0, w)) + offset[0], float(rng.uniform(0, h)) + offset[1], reach)
        seeds = [(int(rng.integers(0, w)), int(rng.integers(0, h)))]
        for args in (
            (prev, shape, [], offset),
            (None, None, seeds, (0, 0)),
            (None, None, [], offset),
        ):
            a, sa = FAST.pick(m, *args)
            b, sb = REF.pick(m, *args)
            assert np.array_equal(a, b) and sa == sb, (density, args[1:])
    squares = np.zeros((60, 90), np.uint8)
    for y, x in rng.integers(0, 27, (12, 2)) * [2, 3]:
        squares[y : y + 3, x : x + 3] = 1
    a, sa = FAST.pick(squares, None, None, [])
    b, sb = REF.pick(squares, None, None, [])
    assert np.array_equal(a, b) and sa == sb


def test_the_depth_band_equals_inrange_for_every_16_bit_depth():
    """Every uint16 value against the reference's bounds (inRange rounds them half to
    even) and its "behind" comparison, at references that put the bounds on .5."""
    depth = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    color = np.full((256, 256, 3), 200, np.uint8)
    lut = np.ones(32768, bool)
    for ref_units, band_m in [(1000.0, 0.3), (700.5, 0.1005), (2.0, 0.3), (65000.0, 0.7)]:
        band = (band_m, 0.001, 0.0)
        a = FAST.candidates(color, depth, lut, ref_units, band, None)
        b = REF.candidates(color, depth, lut, ref_units, band, None)
        assert np.array_equal(a > 0, b > 0), ref_units


def test_float_depth_bands_equal_the_reference_at_the_bounds():
    ref, band_m = 0.9, 0.3
    edges = [np.float32(ref - band_m), np.float32(ref + band_m), np.float32(0.0)]
    vals = np.concatenate([[np.nextafter(e, e - 1), e, np.nextafter(e, e + 1)] for e in edges])
    vals = np.concatenate([vals, [np.nan, -1.0, 0.9, 2.0, np.inf]]).astype(np.float32)
    depth = np.tile(vals, (4, 1))
    color = np.full((*depth.shape, 3), 200, np.uint8)
    for d in (depth, depth.astype(np.float64)):
        a = FAST.candidates(color, d, np.ones(32768, bool), ref, (band_m, 0.001, 0.0), None)
        b = REF.candidates(color, d, np.ones(32768, bool), ref, (band_m, 0.001, 0.0), None)
        assert np.array_equal(a > 0, b > 0)


@pytest.mark.parametrize("seed", range(4))
def test_the_leading_edge_equals_the_distance_transform(seed):
    """Cloth-coloured pixels behind the band near / far from the band's pixels: kept
    exactly where the precise Euclidean distance transform is <= ceil(lead)."""
    rng = np.random.default_rng(seed)
    h, w = 120, 160
    inside = _blobs(rng, h, w, 0.3).astype(bool)
    depth = np.where(inside, 1000, 1500).astype(np.uint16)
    depth[rng.random((h, w)) < 0.05] = 0
    color = np.where(_blobs(rng, h, w, 0.7)[..., None] > 0, 200, 10).astype(np.uint8)
    color = np.repeat(color, 3, axis=2)
    lut = np.zeros(32768, bool)
    lut[(25 << 10) | (25 << 5) | 25] = True
    for reach in (None, 10.0, 50.0, 120.0, 400.0):
        a = FAST.candidates(color, depth, lut, 1000.0, (0.3, 0.001, 0.06), reach)
        b = REF.candidates(color, depth, lut, 1000.0, (0.3, 0.001, 0.06), reach)
        assert np.array_equal(a > 0, b > 0), reach


def test_the_median_depth_equals_numpy():
    rng = np.random.default_rng(0)
    for n in (1, 2, 7, 1000, 1001):
        depth = rng.integers(0, 3, (40, 50)).astype(np.uint16) * rng.integers(1, 4000, (40, 50))
        mask = np.zeros((40, 50), bool)
        mask.flat[rng.choice(2000, n, replace=False)] = True
        assert FAST.median_depth(mask, depth.astype(np.uint16)) == REF.median_depth(
            mask, depth.astype(np.uint16)
        )


def _same_tracks(frames, config, prompt=None):
    fast, ref = ClassicalTracker(config, 0, "numba"), ClassicalTracker(config, 0, "numpy")
    for i, frame in enumerate(frames):
        a = fast.step(frame, prompt if i == 0 else None)
        b = ref.step(frame, prompt if i == 0 else None)
        assert np.array_equal(a, b), f"frame {i}: {np.count_nonzero(a != b)} pixels differ"
        assert (fast.last_flags, fast.last_confidence) == (ref.last_flags, ref.last_confidence)
        assert fast.depth_ref == ref.depth_ref
    return i + 1


def test_star_scene_tracks_are_equal():
    """Depth band, holes, a cloth-coloured distractor behind the band, spin and scale."""
    assert _same_tracks([f for f, _ in StarScene().frames(40)], ClassicalConfig()) == 40


def test_twin_session_tracks_are_equal(small_twin_session):
    from kerchief.stage.options import ProcessOptions
    from kerchief.stage.prepare import prepare_session

    options = ProcessOptions()
    prepared = prepare_session(small_twin_session, options)
    cal = prepared.calibration
    frames = [cal.registered(f, options.register_depth) for f in prepared.reader.frames()]
    _same_tracks(frames, ClassicalConfig(depth_scale=cal.depth.depth_scale))


def test_real_d435_frame_tracks_are_equal():
    """librealsense's real recording, moved a few pixels a frame (holes, flying pixels)."""
    from conftest import pyrealsense2_problem
    from kerchief.sources.realsense import RealSenseSource
    from realsense_samples import D435_BAG, D435_BAG_SHA256, real_recording

    if pyrealsense2_problem():
        pytest.skip(pyrealsense2_problem())
    with RealSenseSource(file=real_recording(D435_BAG, D435_BAG_SHA256), max_pair_gap_ms=150) as s:
        frame = next(iter(s))
    frames = [
        Frame(i, i, np.roll(frame.color, 3 * i, axis=1), np.roll(frame.depth, 3 * i, axis=1))
        for i in range(8)
    ]
    _same_tracks(frames, ClassicalConfig(depth_scale=0.001))


@pytest.mark.parametrize("index", range(4))
def test_real_photographs_tracked_on_colour_alone_are_equal(index):
    """aRTF's real photographs (colour only: GrabCut's mixtures, the drift hold), each
    shifted a few pixels a frame, past the 10th frame (the mixtures' first refit)."""
    _, rgb, _, _ = reference("artf")[index]
    frames = [Frame(i, i, np.roll(rgb, 2 * i, axis=0), None) for i in range(12)]
    _same_tracks(frames, ClassicalConfig(), parse_box("140,25,425,240"))


def test_the_colour_grid_distances_equal_einsum():
    """The compiled Mahalanobis distances are the same numbers NumPy's einsum gives (the
    colour tables, built from them, stay what they were)."""
    from kerchief.segmentation.colour import _GRID
    from kerchief.segmentation.track_kernel import mahalanobis

    rng = np.random.default_rng(5)
    for _ in range(10):
        a = rng.normal(size=(3, 3))
        cov = a @ a.T * rng.uniform(10, 3000) + np.eye(3) * 16
        mean, inv = rng.uniform(0, 255, 3), np.linalg.inv(cov)
        d = _GRID - mean
        assert np.array_equal(mahalanobis(_GRID, mean, inv), np.einsum("ij,jk,ik->i", d, inv, d))


def test_the_compiled_linear_colour_table_equals_numpys_broadcast_sum():
    """The Gaussians' table: the same sums in the same order, so the same cells on either
    side of the threshold, ties and near-ties included."""
    from kerchief.segmentation.track_kernel import linear_table

    rng = np.random.default_rng(3)
    for scale in (1e-3, 1.0, 1e3):
        r, g, b = (rng.normal(size=32) * scale for _ in range(3))
        b[:4] = -(r[0] + g[0]), -(r[1] + g[2]), np.nextafter(-(r[3] + g[3]), 0), 0.0
        out = np.empty(32**3, bool)
        linear_table(r, g, b, 0.0, out)
        ref = (r[:, None, None] + g[None, :, None] + b[None, None, :]).ravel() > 0.0
        assert np.array_equal(out, ref), scale


@needs_avx
def test_the_bit_packed_morphology_is_packed_vector_code():
    """The word-wise OR / AND and shifts of the bit-packed rows: 64 pixels a word, and
    several words a vector instruction."""
    import re

    import numba

    from kerchief.segmentation import bitmorph

    fn = numba.njit(nogil=True, error_model="numpy")(bitmorph.morph_bits.py_func)  # uncached
    src = np.zeros((10, 8), np.uint64)
    fn(src, 500, *FAST._element, False, np.zeros((2, 10, 8), np.uint64), src.copy())
    asm = next(iter(fn.inspect_asm().values()))
    packed = re.findall(r"^\s*vp(or|and|srlv?q|sllv?q)\w*\s.*%[yz]mm", asm, re.M)
    assert len(packed) >= 8, f"only {len(packed)} packed integer ops in the morphology"


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_seed_in_frame_pixels_picks_its_region_in_a_window(backend):
    """Analytic: a window at (x 40, y 30) of the frame holds a large region and a small one;
    with no previous mask the seed, given in frame pixels, picks the small one."""
    fp = FramePass(morph_px=3, min_region_px=20, backend=backend)
    win = np.zeros((60, 80), np.uint8)
    win[5:45, 5:45] = 1  # large
    win[10:20, 60:75] = 1  # small, window pixels x 60..74, y 10..19
    mask, shape = fp.pick(win, None, None, [(40 + 66, 30 + 14)], offset=(40, 30))
    assert mask[14, 66] and not mask[20, 20]
    assert shape is not None and abs(shape[0] - (40 + 67)) < 1 and abs(shape[1] - (30 + 14.5)) < 1


@pytest.mark.parametrize("seed", range(4))
def test_the_window_pass_reads_the_frame_in_place_as_the_reference_crops_it(seed):
    """The compiled pass over a window of the frame (read in place, packed throughout,
    regions chosen and painted in one call with their median depth) against the
    reference's copy of the window: the same mask, shape, kept box, area and depth."""
    rng = np.random.default_rng(seed)
    h, w = 150, 230
    inside = _blobs(rng, h, w, 0.4).astype(bool)
    depth = np.where(inside, rng.integers(950, 1050, (h, w)), 1500).astype(np.uint16)
    depth[rng.random((h, w)) < 0.05] = 0
    color = np.repeat(np.where(_blobs(rng, h, w, 0.6)[..., None] > 0, 200, 10), 3, axis=2)
    lut = np.zeros(32768, bool)
    lut[(25 << 10) | (25 << 5) | 25] = True
    prev = _blobs(rng, h, w, 0.5).astype(bool)
    y0, x0 = int(rng.integers(0, 40)), int(rng.integers(0, 60))
    win = (y0, y0 + int(rng.integers(60, h - y0)), x0, x0 + int(rng.integers(63, w - x0)))
    shape = (float(rng.uniform(x0, win[3])), float(rng.uniform(y0, win[1])), 60.0)
    for prev_arg, shape_arg, seeds in ((prev, shape, []), (None, None, [(x0 + 5, y0 + 5)])):
        got = []
        for fp in (FAST, REF):
            out = np.zeros((win[1] - win[0], win[3] - win[2]), bool)
            _, s = fp.window(color.astype(np.uint8), depth, win, lut, 1000.0,
                             (0.3, 0.001, 0.06), 80.0, prev_arg, shape_arg, seeds, out)  # fmt: skip
            depth_ref = (
                fp.kept_depth
                if fp.depth_counted
                else fp.median_depth(
                    np.pad(out, ((win[0], h - win[1]), (win[2], w - win[3]))), depth
                )
            )
            assert fp.depth_counted == (fp is FAST and out.any())  # counted as painted
            got.append((out, s, fp.kept_box, fp.kept_area, depth_ref))
        (a, sa, ba, na, da), (b, sb, bb, nb, db) = got
        assert np.array_equal(a, b) and (sa, ba, na, da) == (sb, bb, nb, db)
        assert na == np.count_nonzero(a)


def _frame_mask(rng, h, w, where):
    """A blob mask of an h x w frame, cut to touch the frame's edges as ``where`` says."""
    mask = _blobs(rng, h, w, 0.45).astype(bool)
    if where == "inside":
        mask[: h // 4], mask[-h // 4 :], mask[:, : w // 4], mask[:, -w // 4 :] = (False,) * 4
    elif where == "corner":
        mask[h // 2 :], mask[:, w // 2 :] = False, False
    return mask


@pytest.mark.parametrize("seed", range(3))
def test_colour_learning_sums_equal_the_learning_masks_sums(seed):
    """The compiled learning sums (the mask's box eroded and dilated, the background as the
    frame less the dilated mask) against the class sums of the whole-frame masks the
    reference makes with OpenCV's erosion and dilation: masks inside, in a corner,
    touching every edge, one pixel, frames 1 to 130 pixels wide, box given or found."""
    from kerchief.metrics.kernel_common import bbox
    from kerchief.segmentation.colour import class_sums

    rng = np.random.default_rng(seed)
    for h, w in [(1, 1), (7, 63), (40, 64), (61, 65), (90, 130)]:
        color = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        for where in ("inside", "corner", "edges", "pixel"):
            mask = _frame_mask(rng, h, w, where)
            if where == "pixel" or not mask.any():
                mask = np.zeros((h, w), bool)
                mask[rng.integers(0, h), rng.integers(0, w)] = True
            ref = class_sums(color, *REF.learning_split(mask), "numpy")
            assert np.array_equal(FAST.learning_sums(color, mask), ref), (h, w, where)
            box = bbox(mask.view(np.uint8))
            assert np.array_equal(FAST.learning_sums(color, mask, box), ref), (h, w, where)
    bright = np.full((5, 32768, 3), 255, np.uint8)  # the widest row uint32 sums hold
    mask = np.zeros(bright.shape[:2], bool)
    mask[1:4, 100:30000] = True
    ref = class_sums(bright, *REF.learning_split(mask), "numpy")
    assert np.array_equal(FAST.learning_sums(bright, mask), ref)


@pytest.mark.parametrize("shape", [(1, 70), (2, 5), (30, 1), (57, 130), (120, 200)])
def test_the_pass_counts_the_mask_pixels_on_the_frame_edge_as_edge_touch(shape):
    """The edge pixels the compiled pass counts as it paints (the track's border test),
    against edge_touch of the painted mask: windows on and off each edge of the frame,
    frames of one row or column (whose edges count twice)."""
    from kerchief.segmentation.track import edge_touch

    rng = np.random.default_rng(shape[0] * shape[1])
    h, w = shape
    color = np.repeat(np.where(_blobs(rng, h, w, 0.6)[..., None] > 0, 200, 10), 3, axis=2)
    lut = np.zeros(32768, bool)
    lut[(25 << 10) | (25 << 5) | 25] = True
    fp = FramePass(3, 1, "numba")
    windows = [(0, h, 0, w), (0, max(1, h // 2), 0, max(1, w // 2)), (h // 3, h, w // 3, w)]
    counted = 0
    for win in windows:
        mask = np.zeros((h, w), bool)
        fp.window(color.astype(np.uint8), None, win, lut, None, (0.3, 0.001, 0.06), None,
                  None, None, [], mask[win[0] : win[1], win[2] : win[3]])  # fmt: skip
        if fp.kept_edge is not None:  # painted by the compiled pass itself
            assert fp.kept_edge / (2 * (h + w) - 4) == edge_touch(mask), win
            counted += 1
    assert counted


def test_the_window_pass_that_keeps_many_regions_equals_the_reference():
    """Many separate regions near the previous mask's centre: the compiled pass hands them
    to NumPy's order of summing (at least MANY_KEPT kept), the same mask and statistics."""
    h, w = 120, 160
    color = np.full((h, w, 3), 10, np.uint8)
    for y, x in [(20, 20), (20, 90), (70, 30), (70, 110), (95, 70)]:
        color[y : y + 18, x : x + 22] = 200
    lut = np.zeros(32768, bool)
    lut[(25 << 10) | (25 << 5) | 25] = True
    prev = np.zeros((h, w), bool)
    prev[25:30, 25:30] = True
    got, many = [], []
    fast = FramePass(3, 16, "numba")
    pick_many = fast._pick_many
    fast._pick_many = lambda *a: many.append(1) or pick_many(*a)  # type: ignore[method-assign]
    for fp in (fast, FramePass(3, 16, "numpy")):
        out = np.zeros((h - 10, w - 4), bool)
        _, s = fp.window(color, None, (5, h - 5, 2, w - 2), lut, None, (0.3, 0.001, 0.06),
                         None, prev, (80.0, 60.0, 70.0), [], out)  # fmt: skip
        got.append((out, s, fp.kept_box, fp.kept_area))
    (a, sa, ba, na), (b, sb, bb, nb) = got
    assert np.array_equal(a, b) and (sa, ba, na) == (sb, bb, nb)
    assert many  # the compiled pass handed the choice over
    assert na == 5 * (18 * 22 - 4)  # each rectangle, less 4 corners the opening's cross cuts


@pytest.mark.parametrize("dtype", [np.uint16, np.int32])
def test_integer_depth_bands_in_the_depths_own_type_equal_the_reference(dtype):
    """The band's limits in the depth's own type (clipped at its largest value) keep what
    inRange keeps, near the top of uint16 and for a wider integer depth."""
    depth = np.concatenate([np.arange(64000, 65536), np.arange(0, 3064)]).astype(dtype)
    depth = depth.reshape(-1, 100)
    color = np.full((*depth.shape, 3), 200, np.uint8)
    lut = np.ones(32768, bool)
    for ref_units, band_m in [(65535.0, 0.3), (65300.5, 0.5), (1500.0, 0.3), (1.0, 0.2)]:
        band = (band_m, 0.001, 0.0)
        a = FAST.candidates(color, depth, lut, ref_units, band, None)
        b = REF.candidates(color, depth, lut, ref_units, band, None)
        assert np.array_equal(a > 0, b > 0), (ref_units, band_m)


@needs_avx
def test_the_candidate_pass_is_packed_vector_code():
    """The table cells and the band test of the candidate pass run in vector registers
    (the table read between them is the one scalar loop)."""
    import re

    import numba

    from kerchief.segmentation import frame_pass, track_kernel

    fn = numba.njit(nogil=True, error_model="numpy")(track_kernel.candidate_words.py_func)
    color = np.zeros((8, 200, 3), np.uint8)
    depth = np.zeros((8, 200), np.uint16)
    args = frame_pass._candidate_args(color, depth, (0, 8, 0, 200), np.ones(32768, bool),
                                      1000.0, (0.3, 0.001, 0.06), 50.0)  # fmt: skip
    fn(*args, np.zeros((8, 4), np.uint64), np.zeros(1600, np.int64),
       np.zeros(200, np.uint16), np.zeros(192 * 4, np.bool_))  # fmt: skip
    asm = next(iter(fn.inspect_asm().values()))
    shifts = re.findall(r"^\s*vps(rl|ll)v?w\s.*%[yz]mm", asm, re.M)  # 16-bit cells
    compares = re.findall(r"^\s*vpcmp\w*w\s.*%[xyz]mm", asm, re.M)  # 16-bit depth
    assert len(shifts) >= 2 and len(compares) >= 2, (len(shifts), len(compares))


@needs_avx
def test_the_learning_sums_of_the_whole_frame_are_packed_32_bit_vector_code():
    """The whole frame's colour sums in uint32 lanes (8 or 16 a vector, not 64-bit ones)."""
    import re

    import numba

    from kerchief.segmentation.track_kernel import learning_sums

    fn = numba.njit(nogil=True, error_model="numpy")(learning_sums.py_func)  # uncached
    words = np.zeros((4, 1), np.uint64)
    fn(np.zeros((4, 64, 3), np.uint8), 0, 0, words, words, 64, np.zeros((3, 10), np.int64))
    asm = next(iter(fn.inspect_asm().values()))
    sums = re.findall(r"^\s*vpaddd\s.*%[yz]mm", asm, re.M)  # the ten row sums' lanes
    assert len(sums) >= 9, f"only {len(sums)} packed 32-bit additions"
