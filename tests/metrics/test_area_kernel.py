"""The compiled area and soft-edge paths against their NumPy references: twin frames at
640x480 (registered, segmented as process does), the real D435 recording, and analytic
discs with holes, flying pixels and tiny masks; the compiled path's own shortcuts (loose
boxes, scratch a larger frame left, NumPy's mean) change nothing, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kerchief.metrics import pinhole_area
from kerchief.segmentation.soft_edge import edge_coverage
from realsense_samples import D435_BAG, D435_BAG_SHA256, real_recording

REL = 1e-9


def _same(mask, depth, fx, fy, scale, cx, cy, coverage):
    ref = pinhole_area(mask, depth, fx, fy, scale, cx=cx, cy=cy, coverage=coverage,
                       backend="numpy")  # fmt: skip
    fast = pinhole_area(mask, depth, fx, fy, scale, cx=cx, cy=cy, coverage=coverage)
    assert (fast.mask_px, fast.valid_px, fast.flags) == (ref.mask_px, ref.valid_px, ref.flags)
    for name in ("median_depth_m", "area_m2_median", "valid_depth_fraction"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a == b or (math.isnan(a) and math.isnan(b)), name
    a, b = fast.area_m2_per_pixel, ref.area_m2_per_pixel
    assert a == pytest.approx(b, rel=REL) or (math.isnan(a) and math.isnan(b))
    return ref


@pytest.fixture(scope="module")
def twin_frames(tmp_path_factory):
    """Every third frame of a 0.5 s 640x480 D435 twin session, registered and segmented."""
    from kerchief.segmentation.classical import ClassicalConfig, ClassicalTracker
    from kerchief.stage.options import ProcessOptions
    from kerchief.stage.prepare import prepare_session
    from kerchief.twin.run import record_twin_session

    root = tmp_path_factory.mktemp("twin640") / "s"
    record_twin_session(root, "accel", duration_s=0.5, seed=5)
    options = ProcessOptions()
    prepared = prepare_session(root, options)
    cal = prepared.calibration
    tracker = ClassicalTracker(ClassicalConfig(depth_scale=cal.depth.depth_scale), 0)
    out = []
    for i, frame in enumerate(prepared.reader.frames()):
        frame = cal.registered(frame, options.register_depth)
        mask = tracker.step(frame, options.prompt() if i == 0 else None)
        if i % 3 == 0:
            out.append((frame.color, frame.depth, mask))
    return out, cal.measuring


def test_twin_frames_equal_the_reference(twin_frames):
    frames, k = twin_frames
    assert len(frames) >= 4 and frames[0][0].shape == (480, 640, 3)
    for color, depth, mask in frames:
        assert mask.sum() > 1000
        cov = edge_coverage(color, mask)
        np.testing.assert_array_equal(cov, edge_coverage(color, mask, backend="numpy"))
        assert (cov != mask).sum() > 100  # the band's fractions were read
        for coverage in (None, cov):
            _same(mask, depth, k.fx, k.fy, k.depth_scale, k.cx, k.cy, coverage)
        _boxes_change_nothing(color, mask, depth, k.fx, k.fy, k.depth_scale, k.cx, k.cy)


def _boxes_change_nothing(color, mask, depth, fx, fy, scale, cx, cy):
    """The boxes frame_values hands over (the mask's, the coverage's) give the figures
    the compiled path finds without them, bit for bit."""
    from kerchief.metrics.kernel_common import bbox
    from kerchief.segmentation.soft_edge import edge_coverage_boxed

    box = bbox(mask.view(np.uint8))
    cov, cov_box = edge_coverage_boxed(color, mask, box)
    plain = pinhole_area(mask, depth, fx, fy, scale, cx=cx, cy=cy, coverage=cov)
    boxed = pinhole_area(mask, depth, fx, fy, scale, cx=cx, cy=cy, coverage=cov,
                         mask_box=box, coverage_box=cov_box)  # fmt: skip
    assert boxed == plain


def test_real_d435_frame_equals_the_reference():
    """librealsense's recording: real holes, noise and flying pixels; the mask is a depth
    band of the scene (a real surface with ragged edges)."""
    from conftest import pyrealsense2_problem
    from kerchief.sources.realsense import RealSenseSource

    if pyrealsense2_problem():
        pytest.skip(pyrealsense2_problem())
    with RealSenseSource(file=real_recording(D435_BAG, D435_BAG_SHA256), max_pair_gap_ms=150) as s:
        frame = next(iter(s))
    color, depth = frame.color, frame.depth
    valid = depth[depth > 0]
    lo, hi = np.percentile(valid, [15, 65])
    for mask in ((depth >= lo) & (depth <= hi), (depth > 0) & (depth <= hi)):
        mask[:40] = False  # and the image edges: the cut box and its reflected border
        cov = edge_coverage(color, mask)
        np.testing.assert_array_equal(cov, edge_coverage(color, mask, backend="numpy"))
        for coverage in (None, cov):
            _same(mask, depth, 613.2, 613.4, 0.001, 319.9, 239.2, coverage)
        _boxes_change_nothing(color, mask, depth, 613.2, 613.4, 0.001, 319.9, 239.2)
    edge = np.zeros_like(mask)
    edge[300:, :200] = depth[300:, :200] > 0  # touches the bottom and left edges
    _same(edge, depth, 613.2, 613.4, 0.001, 319.9, 239.2, edge_coverage(color, edge))


def test_analytic_cases_equal_the_reference():
    from test_metrics_area import FX, FY, render_tilted_disc

    rng = np.random.default_rng(11)
    for radius, z0, tilt in ((0.1, 1.0, 0.0), (0.2, 0.6, 0.7), (0.05, 0.45, 0.3)):
        mask, depth = render_tilted_disc(radius, z0, tilt)
        ys, xs = np.nonzero(mask)
        pick = rng.permutation(ys.size)[: ys.size // 8]
        depth[ys[pick[::3]], xs[pick[::3]]] = np.nan  # holes
        depth[ys[pick[1::3]], xs[pick[1::3]]] *= 1.3  # flying pixels
        depth[ys[pick[2::3]], xs[pick[2::3]]] = -1.0
        cov = np.clip(
            mask + rng.uniform(-0.3, 0.3, mask.shape) * (rng.random(mask.shape) < 0.05), 0, 1
        )
        for coverage in (None, cov.astype(np.float32)):
            _same(mask, depth, FX, FY, 0.001, 320.0, 240.0, coverage)
            units = np.nan_to_num(depth / 0.001).clip(0, 65535).astype(np.uint16)
            _same(mask, units, FX, FY, 0.001, 320.0, 240.0, coverage)
    tiny = np.zeros((480, 640), bool)
    tiny[100:105, 200:206] = True  # 30 px: below the fit's minimum, the plain Z^2
    _same(tiny, np.full((480, 640), 0.8, np.float32), FX, FY, 0.001, 320.0, 240.0, None)
    _same(tiny, np.zeros((480, 640), np.uint16), FX, FY, 0.001, 320.0, 240.0, None)
    _same(np.zeros((480, 640), bool), np.ones((480, 640)), FX, FY, 0.001, 320.0, 240.0, None)


def test_depth_types_and_scales_equal_the_reference():
    """The median counted from 8- and 16-bit depth units (and found by selection for wider
    integers and floats) equals NumPy's median of the converted depth, holes included; a
    scale so small that every depth underflows to 0 leaves no valid depth."""
    from test_metrics_area import FX, FY, render_tilted_disc

    mask, depth = render_tilted_disc(0.2, 0.6, 0.7)
    rng = np.random.default_rng(4)
    units = np.nan_to_num(depth / 0.001).clip(0, 65535).astype(np.uint16)
    units[rng.random(units.shape) < 0.1] = 0
    for dt in (np.uint16, np.int32, np.int64, np.float32):
        _same(mask, units.astype(dt), FX, FY, 0.001, 320.0, 240.0, None)
    small = (units // 300).astype(np.uint8)  # few distinct values: ties at the middle
    for d in (small, small > 1):
        _same(mask, d, FX, FY, 0.25, 320.0, 240.0, None)
    got = _same(mask, units, FX, FY, 1e-50, 320.0, 240.0, None)
    assert got.valid_px == 0


def _disc_case(rng, radius, z0, tilt, shift=(0, 0)):
    """A tilted disc (moved by ``shift`` px, so it may leave the image) with holes and
    flying pixels, and a coverage that spills 1-2 px past its edge."""
    from test_metrics_area import FX, FY, render_tilted_disc

    mask, depth = render_tilted_disc(radius, z0, tilt)
    mask, depth = np.roll(mask, shift, (0, 1)), np.roll(depth, shift, (0, 1))
    ys, xs = np.nonzero(mask)
    pick = rng.permutation(ys.size)[: ys.size // 20]
    depth[ys[pick[::2]], xs[pick[::2]]] = np.nan
    depth[ys[pick[1::2]], xs[pick[1::2]]] *= 1.3
    grown = cv2_dilate(mask, 2)
    cov = np.where(mask, 1.0, np.where(grown, rng.uniform(0.0, 0.8, mask.shape), 0.0))
    return mask, depth, cov.astype(np.float32), FX, FY


def cv2_dilate(mask, px):
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def test_a_loose_coverage_box_changes_nothing():
    """Any box that holds the coverage gives the sum the tight box gives, bit for bit: the
    whole image, the mask's box grown by 19 px (as the soft edge hands over), cut at the
    image's edges, for a cloth in the middle and one cut by the top-left corner (where
    the Gaussian of a pixel without a patch reflects)."""
    from kerchief.metrics.kernel_common import bbox

    rng = np.random.default_rng(21)
    for shift in ((0, 0), (-200, -260), (190, 250)):
        mask, depth, cov, fx, fy = _disc_case(rng, 0.2, 0.7, 0.4, shift)
        h, w = mask.shape
        r0, r1, c0, c1 = bbox(mask.view(np.uint8))
        tight = bbox((cov > 0).view(np.uint8))
        grown = (max(r0 - 19, 0), min(r1 + 19, h), max(c0 - 19, 0), min(c1 + 19, w))
        ref = _same(mask, depth, fx, fy, 0.001, 320.0, 240.0, cov)
        for box in (None, tight, grown, (0, h, 0, w)):
            got = pinhole_area(mask, depth, fx, fy, cx=320.0, cy=240.0, coverage=cov,
                               coverage_box=box)  # fmt: skip
            first = pinhole_area(mask, depth, fx, fy, cx=320.0, cy=240.0, coverage=cov)
            assert got == first, (shift, box)
        assert ref.mask_px == mask.sum()


def test_scratch_a_larger_frame_left_changes_nothing():
    """The thread's scratch arrays keep what the last frame wrote (only the parts a frame
    reads are cleared): poisoned with NaN after a large cloth, a smaller one, one at the
    image's edge and a tiny one still equal the reference."""
    from kerchief.metrics import kernel_common

    rng = np.random.default_rng(5)
    big = _disc_case(rng, 0.25, 0.5, 0.2)
    _same(big[0], big[1], big[3], big[4], 0.001, 320.0, 240.0, big[2])
    for name in ("pts", "inv", "work", "grid", "tmp", "patch", "row_end"):
        buf = getattr(kernel_common._LOCAL, name)
        buf[...] = np.nan if buf.dtype.kind == "f" else -(2**40) if buf.dtype.kind == "i" else 1
    for radius, shift in ((0.08, (0, 0)), (0.2, (-215, 0)), (0.012, (0, 0))):
        mask, depth, cov, fx, fy = _disc_case(rng, radius, 0.8, 0.5, shift)
        for coverage in (None, cov):
            _same(mask, depth, fx, fy, 0.001, 320.0, 240.0, coverage)


def test_the_mean_patch_is_numpys_mean_bit_for_bit():
    """The compiled mean sums as NumPy's pairwise add.reduce does (the per-pixel area
    without coverage is mask_px times it: the same number as ``np.mean`` gives)."""
    from kerchief.metrics.kernel_common import pairwise_sum

    rng = np.random.default_rng(8)
    sizes = [*range(1, 300), 1023, 1024, 1025, 4096, 8191, 8192, 8193, 40_000, 307_200]
    for n in sizes:
        x = rng.random(n) * 10.0 ** rng.uniform(-3, 3, n)
        assert (0.0 + pairwise_sum(x, n)) / n == np.mean(x), n
