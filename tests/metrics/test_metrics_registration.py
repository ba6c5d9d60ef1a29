"""Depth registered to the colour camera: analytic geometry, then librealsense's rs.align.

rs.align keeps the depth sensor's own z; ours stores the colour camera's z by default, so
the comparison is made twice: ``z_frame="depth"`` against rs.align as it is, and the
default against rs.align's values moved to the colour frame by the inverse geometry.
"""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.errors import DataError
from kerchief.metrics import needs_registration, register_depth_to_color
from kerchief.types import Intrinsics
from realsense_samples import (
    D435_BAG,
    D435_BAG_SHA256,
    D435_COLOR_K,
    D435_DEPTH_K,
    D435_DEPTH_SCALE_M,
    D435_TRANSLATION_M,
    d435_rotation,
    real_recording,
)

I3, ZERO = np.eye(3), np.zeros(3)


def _k(w=320, h=240, fx=300.0, fy=300.0, cx=159.5, cy=119.5, scale=0.001) -> Intrinsics:
    return Intrinsics(w, h, fx, fy, cx, cy, depth_scale=scale)


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


# --- analytic cases -------------------------------------------------------------------


@pytest.mark.parametrize("fill", [True, False])
@pytest.mark.parametrize(
    "k, top",
    [
        (_k(), 4000),
        # float32 corners: 1280 px wide, an off-grid centre and the whole uint16 range
        (_k(w=1280, h=720, fx=1203.0, fy=1203.0, cx=639.87, cy=359.29), 65535),
    ],
)
def test_same_camera_is_the_identity(fill, k, top):
    rng = np.random.default_rng(3)
    depth = rng.integers(300, top, size=(k.height, k.width)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0  # holes stay holes
    assert not needs_registration(k, k, I3, ZERO)
    out = register_depth_to_color(depth, k, k, I3, ZERO, fill_splat_gaps=fill)
    np.testing.assert_array_equal(out, depth)


def test_needs_registration_when_cameras_differ():
    k = _k()
    assert needs_registration(k, _k(fx=301.0), I3, ZERO)
    assert needs_registration(k, _k(w=640, h=480), I3, ZERO)
    assert needs_registration(k, k, I3, [0.015, 0.0, 0.0])
    assert needs_registration(k, k, _rot_y(0.5), ZERO)
    assert not needs_registration(k, _k(scale=0.0001), I3, ZERO)  # units are kept anyway


def test_a_patch_at_known_depth_lands_where_the_baseline_puts_it():
    """A square at Z seen by a second camera b to the side moves by fx_c * b / Z pixels."""
    z_m, b_m, scale = 0.8, 0.015, 0.0001  # D405-like 0.1 mm units
    dk = Intrinsics(*D435_DEPTH_K, depth_scale=scale)
    ck = Intrinsics(*D435_COLOR_K, depth_scale=scale)
    depth = np.zeros((dk.height, dk.width), np.uint16)
    ua, ub, va, vb = 300, 339, 200, 229  # depth pixels of the patch (inclusive)
    depth[va : vb + 1, ua : ub + 1] = round(z_m / scale)
    out = register_depth_to_color(depth, dk, ck, I3, [b_m, 0.0, 0.0])
    rows, cols = np.nonzero(out)
    assert set(np.unique(out[rows, cols])) == {round(z_m / scale)}  # a plane keeps its Z

    def colour_u(u_d):  # geometry: X = (u - cx) Z / fx in depth, X + b in colour
        return ck.fx * ((u_d - dk.cx) * z_m / dk.fx + b_m) / z_m + ck.cx

    def colour_v(v_d):
        return ck.fy * ((v_d - dk.cy) / dk.fy) + ck.cy

    # every colour pixel overlapping the patch's projected outline, and no other
    lo_u, hi_u = colour_u(ua - 0.5), colour_u(ub + 0.5)
    lo_v, hi_v = colour_v(va - 0.5), colour_v(vb + 0.5)
    assert cols.min() == int(np.floor(lo_u + 0.5)) and cols.max() == int(np.floor(hi_u + 0.5))
    assert rows.min() == int(np.floor(lo_v + 0.5)) and rows.max() == int(np.floor(hi_v + 0.5))
    box = out[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    assert (box > 0).all()  # footprints leave no splat gaps
    assert abs(cols.mean() - colour_u((ua + ub) / 2)) < 0.5
    # against the same cameras without the baseline: the disparity fx_c * b / Z (11.5 px)
    _, cols0 = np.nonzero(register_depth_to_color(depth, dk, ck, I3, ZERO))
    assert abs(cols.mean() - cols0.mean() - ck.fx * b_m / z_m) < 0.5
    # centres only: the same patch lands in the same place, with the lattice of gaps
    sparse = register_depth_to_color(depth, dk, ck, I3, [b_m, 0.0, 0.0], fill_splat_gaps=False)
    sr, sc = np.nonzero(sparse)
    assert sc.min() >= cols.min() and sc.max() <= cols.max() and sr.max() <= rows.max()
    assert np.count_nonzero(sparse) == np.count_nonzero(depth)  # one colour pixel each
    assert np.count_nonzero(sparse) < 0.5 * box.size


def test_a_rotated_camera_sees_the_plane_at_its_own_z():
    """A plane z = Z0 in the depth frame, seen by a camera turned 2 deg about y."""
    z0_m, r = 1.0, _rot_y(2.0)
    k = _k()
    depth = np.full((k.height, k.width), round(z0_m / k.depth_scale), np.uint16)
    out = register_depth_to_color(depth, k, k, r, ZERO)
    v, u = np.nonzero(out)
    ray = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.size)])
    # q = s * ray lies on the plane where (R^T q)_z = Z0; its colour-frame z is s
    expected_m = z0_m / (r[:, 2] @ ray)
    got_m = out[v, u] * k.depth_scale
    assert np.abs(got_m - expected_m).max() < 1.5e-3  # 1 mm units, < 1 pixel of slope
    assert np.ptp(expected_m) > 0.01  # the check has something to see
    as_sensor = register_depth_to_color(depth, k, k, r, ZERO, z_frame="depth")
    assert set(np.unique(as_sensor[as_sensor > 0])) == {round(z0_m / k.depth_scale)}


def test_nearest_surface_wins_and_the_occlusion_shadow_stays_a_hole():
    """A near strip before a far wall, seen from a camera b to the side."""
    k = _k(w=480, fx=400.0, cx=239.5)
    z_far, z_near, b = 1.5, 0.5, 0.05
    depth = np.full((k.height, k.width), round(z_far / k.depth_scale), np.uint16)
    depth[:, 200:240] = round(z_near / k.depth_scale)
    out = register_depth_to_color(depth, k, k, I3, [b, 0.0, 0.0])
    shift_near, shift_far = k.fx * b / z_near, k.fx * b / z_far  # 40 and 13.3 px
    row = out[120]
    near_cols = np.flatnonzero(row == round(z_near / k.depth_scale))
    # the strip moved by its own disparity and nothing far shows through it
    assert near_cols.min() == 200 + round(shift_near) and near_cols.max() == 239 + round(shift_near)
    assert np.all(np.diff(near_cols) == 1)
    # background the depth camera could not see (behind the strip) has no depth
    hole = np.flatnonzero(row == 0)
    hole = hole[(hole > 200) & (hole < 240 + shift_near)]
    assert abs(hole.size - (shift_near - shift_far)) <= 1.0
    assert hole.max() == near_cols.min() - 1
    assert set(np.unique(row[row > 0])) == {
        round(z_far / k.depth_scale),
        round(z_near / k.depth_scale),
    }


def test_bad_inputs_are_data_errors():
    k = _k()
    with pytest.raises(DataError, match="shape"):
        register_depth_to_color(np.zeros((10, 10), np.uint16), k, k, I3, ZERO)
    with pytest.raises(DataError, match="integer"):
        register_depth_to_color(np.zeros((240, 320), np.float32), k, k, I3, ZERO)
    with pytest.raises(DataError, match="3x3"):
        register_depth_to_color(np.zeros((240, 320), np.uint16), k, k, np.eye(2), ZERO)
    empty = register_depth_to_color(np.zeros((240, 320), np.uint16), k, _k(w=64, h=48), I3, ZERO)
    assert empty.shape == (48, 64) and not empty.any()


# --- against librealsense's rs.align --------------------------------------------------


def _rs_align(rs, path, tries=3):
    """(raw depth, rs.align depth in the colour grid) for each frameset of a recording.

    Playback starts in real time until ``set_real_time(False)`` lands, and librealsense's
    syncer then pairs frames by arrival: on a loaded machine a 6 fps recording can play
    through with no depth+colour set, so an empty playback is retried."""
    for _ in range(tries):
        out = _rs_align_once(rs, path)
        if out:
            break
    return out


def _rs_align_once(rs, path):
    pipe, cfg = rs.pipeline(), rs.config()
    cfg.enable_device_from_file(str(path), repeat_playback=False)
    profile = pipe.start(cfg)
    profile.get_device().as_playback().set_real_time(False)
    align, out = rs.align(rs.stream.color), []
    try:
        while True:
            ok, frames = pipe.try_wait_for_frames(2000)
            if not ok:
                break
            if frames.get_depth_frame() and frames.get_color_frame():
                raw = np.asanyarray(frames.get_depth_frame().get_data()).copy()
                aligned = np.asanyarray(align.process(frames).get_depth_frame().get_data())
                out.append((raw, aligned.copy()))
    finally:
        pipe.stop()
    return out


def _camera_of(path, max_pair_gap_ms=None):
    from kerchief.sources.realsense import RealSenseSource

    with RealSenseSource(file=path, max_pair_gap_ms=max_pair_gap_ms) as src:
        return src.camera()


def _compare(raw, aligned, cam):
    """Figures of ours against rs.align: sensor z as it is, colour z via inverse geometry."""
    dk, ck = cam.depth_intrinsics(), cam.color_intrinsics()
    r = np.asarray(cam.depth_to_color.rotation)
    t = np.asarray(cam.depth_to_color.translation_m)
    scale = cam.depth_scale_m
    rs_filled = aligned > 0
    figures = {}
    for z_frame in ("depth", "color"):
        ours = register_depth_to_color(raw, dk, ck, r, t, z_frame=z_frame)
        both = rs_filled & (ours > 0)
        v, u = np.nonzero(both)
        ref_m = aligned[v, u] * scale
        if z_frame == "color":  # the colour-frame z of the point rs.align's z_d names
            ray = np.stack([(u - ck.cx) / ck.fx, (v - ck.cy) / ck.fy, np.ones(u.size)])
            ref_m = (ref_m + (r.T @ t)[2]) / (r[:, 2] @ ray)
        dz_mm = np.abs(ours[v, u] * scale - ref_m) * 1e3
        figures[z_frame] = (float(np.median(dz_mm)), both.sum() / rs_filled.sum())
    return figures


def _scene(dk: Intrinsics, rng) -> np.ndarray:
    """A tilted floor-to-wall plane, a near box and holes, in 1 mm units."""
    v, u = np.mgrid[0 : dk.height, 0 : dk.width]
    z_m = 1.1 + 0.4 * v / dk.height + 0.2 * u / dk.width + rng.normal(0, 0.002, v.shape)
    z_m[(abs(u - 250) < 70) & (abs(v - 260) < 60)] = 0.65  # a box in front
    depth = np.round(z_m / dk.depth_scale).astype(np.uint16)
    for _ in range(40):  # dropouts of a few pixels, as stereo depth has
        cu, cv, rad = rng.integers(0, dk.width), rng.integers(0, dk.height), rng.integers(1, 6)
        depth[(u - cu) ** 2 + (v - cv) ** 2 <= rad**2] = 0
    return depth


def test_agrees_with_rs_align_on_a_d435_calibration(tmp_path, requires_pyrealsense2):
    """A scene recorded with the real D435's calibration, aligned by librealsense."""
    from kerchief.capture.manifest import ExtrinsicsModel, IntrinsicsModel
    from kerchief.sources.realsense_recording import StreamSpec, write_stream_recording

    rs = requires_pyrealsense2
    keys = ("width", "height", "fx", "fy", "cx", "cy")
    dkm = IntrinsicsModel(**dict(zip(keys, D435_DEPTH_K, strict=True)))
    ckm = IntrinsicsModel(**dict(zip(keys, D435_COLOR_K, strict=True)))
    dk = dkm.to_intrinsics(D435_DEPTH_SCALE_M)
    rng = np.random.default_rng(7)
    depths = [_scene(dk, rng) for _ in range(2)]
    colors = [np.full((ckm.height, ckm.width, 3), 90, np.uint8) for _ in depths]
    times = [1000.0 + 1000.0 / 6 * i for i in range(len(depths))]
    ext = ExtrinsicsModel(rotation=d435_rotation().tolist(), translation_m=list(D435_TRANSLATION_M))
    path = write_stream_recording(
        tmp_path / "d435.db3",
        list(zip(colors, times, strict=True)),
        list(zip(depths, times, strict=True)),
        StreamSpec(ckm, "rgb8", 6),
        StreamSpec(dkm, "z16", 6),
        D435_DEPTH_SCALE_M,
        ext,
    )
    cam = _camera_of(path)
    pairs = _rs_align(rs, path)
    assert len(pairs) >= 1
    for raw, aligned in pairs:
        figures = _compare(raw, aligned, cam)
        print(f"D435 calibration, synthetic scene: {figures}")
        for z_frame, (median_mm, filled) in figures.items():
            assert median_mm <= 2.0, (z_frame, median_mm)
            assert filled >= 0.98, (z_frame, filled)


def test_agrees_with_rs_align_on_a_real_d435_recording(requires_pyrealsense2):
    """librealsense's own D435 recording (6 fps, depth fx 390, colour fx 613, 14 mm apart)."""
    rs = requires_pyrealsense2
    path = real_recording(D435_BAG, D435_BAG_SHA256)
    cam = _camera_of(path, max_pair_gap_ms=150)  # its nearest pair is 101.6 ms apart
    assert needs_registration(
        cam.depth_intrinsics(),
        cam.color_intrinsics(),
        np.asarray(cam.depth_to_color.rotation),
        np.asarray(cam.depth_to_color.translation_m),
    )
    pairs = _rs_align(rs, path)
    assert len(pairs) >= 1
    for raw, aligned in pairs:
        assert (raw > 0).mean() > 0.5  # a real scene, mostly with depth
        figures = _compare(raw, aligned, cam)
        print(f"real D435 recording: {figures}")
        for z_frame, (median_mm, filled) in figures.items():
            assert median_mm <= 2.0, (z_frame, median_mm)
            assert filled >= 0.98, (z_frame, filled)


@pytest.mark.parametrize("fill", [True, False])
@pytest.mark.parametrize("z_frame", ["color", "depth"])
@pytest.mark.parametrize("color_f", [(613.2, 613.0), (1641.0, 1093.0)])
def test_compiled_path_equals_the_numpy_reference(fill, z_frame, color_f):
    """The default (Numba, one pass) and the NumPy reference give the same image, on a
    D435-like pair of cameras and a scene with steps, holes and grazing depth; and with a
    long colour lens, whose 3-5 pixel wide footprints take the kernel's other splat paths."""
    dk = Intrinsics(640, 480, 390.4, 390.4, 320.5, 238.7, 0.001)
    ck = Intrinsics(640, 480, *color_f, 323.1, 240.9, 0.001)
    rng = np.random.default_rng(7)
    depth = (1480 + rng.normal(0, 20, (480, 640))).astype(np.uint16)
    depth[100:200, 150:300] = 600  # a near box: occlusion and a shadow band
    depth[rng.random((480, 640)) < 0.07] = 0  # holes
    depth[:5] = 3  # 3 mm: footprints too wide to splat are skipped
    r, t = _rot_y(0.74), [0.0143, 0.0001, 0.0003]
    ref = register_depth_to_color(depth, dk, ck, r, t, fill, z_frame, backend="numpy")
    fast = register_depth_to_color(depth, dk, ck, r, t, fill, z_frame)
    np.testing.assert_array_equal(fast, ref)


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by |rotvec| radians about rotvec."""
    angle = float(np.linalg.norm(rotvec))
    kx, ky, kz = rotvec / angle
    k = np.array([[0, -kz, ky], [kz, 0, -kx], [-ky, kx, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


@pytest.mark.parametrize("seed", range(12))
def test_compiled_path_equals_the_numpy_reference_on_random_cameras(seed):
    """Random sizes, focal lengths, centres, depth scales, rotations (~17 deg) and baselines
    (~0.2 m, points behind the colour camera included): every path of the kernel (both
    splats, cut and dropped footprints, both z frames) stays equal to the reference."""
    rng = np.random.default_rng(seed)
    wd, hd, wc, hc = (int(n) for n in rng.integers(30, 200, 4))
    scale = float(rng.choice([0.001, 0.00025, 0.0001]))
    dk = Intrinsics(wd, hd, *rng.uniform(30, 400, 2), *rng.uniform(0, 1, 2) * [wd, hd], scale)
    ck = Intrinsics(wc, hc, *rng.uniform(30, 900, 2), *rng.uniform(0, 1, 2) * [wc, hc], scale)
    r, t = _rotation(rng.normal(0, 0.3, 3)), rng.normal(0, 0.2, 3)
    if seed % 3 == 0:  # the whole uint16 range
        depth = rng.integers(0, 65536, (hd, wd)).astype(np.uint16)
    else:  # 0.2-5 m
        depth = (rng.uniform(0.2, 5.0, (hd, wd)) / scale).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.1] = 0
    for fill in (True, False):
        for z_frame in ("color", "depth"):
            ref = register_depth_to_color(depth, dk, ck, r, t, fill, z_frame, backend="numpy")
            fast = register_depth_to_color(depth, dk, ck, r, t, fill, z_frame)
            np.testing.assert_array_equal(fast, ref, err_msg=f"{fill=} {z_frame=}")


def _kept_outside_window(depth, dk, ck, r, t) -> tuple[int, int, int]:
    """(pixels the footprint pass keeps outside its row's window, pixels inside windows,
    all pixels): the first must be 0 for the window to change nothing."""
    from kerchief.metrics import registration_kernel as rk
    from kerchief.metrics.registration import ray_tables

    col, row, t32, k = ray_tables(dk, ck, r, t)
    wd = depth.shape[1]
    bases, qs = np.empty(wd, np.int32), np.empty(wd, np.uint16)
    sxs, sys_ = np.empty(wd, np.int8), np.empty(wd, np.int8)
    missed, inside = 0, 0
    for v in range(depth.shape[0]):
        a, b = rk._window(depth[v], col, row[v], row[v + 1], t32, k, ck.width, ck.height)
        rk._boxes(depth[v], col, row[v], row[v + 1], t32, k, ck.width, ck.height, True, 16,
                  bases, sxs, sys_, qs, 0, wd)  # fmt: skip
        kept = np.flatnonzero(sxs >= 0)
        missed += int(np.count_nonzero((kept < a) | (kept >= b)))
        inside += max(b - a, 0)
    return missed, inside, depth.size


@pytest.mark.parametrize("seed", range(12))
def test_the_row_window_leaves_out_only_dropped_pixels(seed):
    """Each depth row's window (the pixels whose footprint can reach the colour image,
    from its depth range) holds every pixel the full footprint pass keeps: on random
    cameras (rotations of ~17 deg, baselines of ~0.2 m, points behind the colour camera,
    the whole uint16 range), and it leaves most of a D435's wider depth view out."""
    rng = np.random.default_rng(100 + seed)
    wd, hd, wc, hc = (int(n) for n in rng.integers(30, 200, 4))
    scale = float(rng.choice([0.001, 0.00025, 0.0001]))
    dk = Intrinsics(wd, hd, *rng.uniform(30, 400, 2), *rng.uniform(0, 1, 2) * [wd, hd], scale)
    ck = Intrinsics(wc, hc, *rng.uniform(30, 900, 2), *rng.uniform(0, 1, 2) * [wc, hc], scale)
    r, t = _rotation(rng.normal(0, 0.3, 3)), rng.normal(0, 0.2, 3)
    depth = rng.integers(0, 65536, (hd, wd)).astype(np.uint16)
    if seed % 2:
        depth = (rng.uniform(0.2, 5.0, (hd, wd)) / scale).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.1] = 0
    depth[rng.integers(0, hd)] = 0  # a row without depth
    assert _kept_outside_window(depth, dk, ck, r, t)[0] == 0
    dk = Intrinsics(640, 480, 390.4, 390.4, 320.5, 238.7, 0.001)
    ck = Intrinsics(640, 480, 613.2, 613.0, 323.1, 240.9, 0.001)
    depth = (rng.uniform(0.3, 3.0, (480, 640)) / 0.001).astype(np.uint16)
    missed, inside, total = _kept_outside_window(
        depth, dk, ck, _rot_y(0.74), [0.0143, 0.0001, 0.0003]
    )
    assert missed == 0 and inside < 0.5 * total
