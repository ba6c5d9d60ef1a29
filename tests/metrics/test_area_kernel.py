"""The compiled area and soft-edge paths against their NumPy references: twin frames at
640x480 (registered, segmented as process does), the real D435 recording, and analytic
discs with holes, flying pixels and tiny masks."""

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
