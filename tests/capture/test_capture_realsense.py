"""RealSense import: pairing by timestamp, colour formats, depth units, a real D435 recording.

Recordings are written with pyrealsense2's software device (two sensors with their own
intrinsics, formats, rates and timestamps) and read back through librealsense playback;
the expected pairs come from a brute-force nearest-timestamp search, the expected colours
from the byte layouts and from librealsense's own YUY decoder.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kerchief.capture.manifest import IntrinsicsModel, manifest_from_dict
from kerchief.capture.problems import Problems
from kerchief.cli import main
from kerchief.errors import DataError
from kerchief.sources.color_formats import to_rgb
from kerchief.sources.pairing import StreamPairer, default_pair_tolerance_ms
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

COLOR_K = IntrinsicsModel(width=64, height=48, fx=60.0, fy=60.5, cx=31.5, cy=23.5)
DEPTH_K = IntrinsicsModel(width=48, height=32, fx=40.0, fy=40.0, cx=24.2, cy=15.7)


# --- pairing and formats without a camera library -------------------------------------


def _brute_force_pairs(anchor_t, other_t, tol):
    """Each anchor in order takes the nearest unused later-than-last other within tol."""
    pairs, last = [], -1
    for i, t in enumerate(anchor_t):
        cands = [j for j in range(last + 1, len(other_t)) if abs(other_t[j] - t) <= tol]
        if cands:
            j = min(cands, key=lambda j: abs(other_t[j] - t))
            pairs.append((i, j))
            last = j
    return pairs


@pytest.mark.parametrize(("color_fps", "depth_fps"), [(30, 15), (15, 30), (30, 30), (6, 6)])
def test_pairer_matches_the_nearest_frame_within_half_the_slower_period(color_fps, depth_fps):
    rng = np.random.default_rng(color_fps * 100 + depth_fps)
    nc, nd = 4 * color_fps, 4 * depth_fps  # four seconds of each
    tc = 1000 + np.arange(nc) * 1000 / color_fps + rng.uniform(-2, 2, nc)
    td = 1003 + np.arange(nd) * 1000 / depth_fps + rng.uniform(-2, 2, nd)
    tc = np.delete(tc, [7, 8, nc - 5])  # dropped colour frames
    tol = default_pair_tolerance_ms(color_fps, depth_fps)
    assert tol == pytest.approx(500 / min(color_fps, depth_fps))
    pairer = StreamPairer(tol, color_fps, depth_fps)
    events = sorted(
        [(t, "color", i) for i, t in enumerate(tc)] + [(t, "depth", i) for i, t in enumerate(td)]
    )
    got = []
    for t, stream, i in events:
        pairer.push(stream, t, i, i)
        while (p := pairer.pop()) is not None:
            got.append((p[0], p[1]))
    pairer.end()
    while (p := pairer.pop()) is not None:
        got.append((p[0], p[1]))
    if color_fps < depth_fps:
        expected = [(i, j) for i, j in _brute_force_pairs(tc, td, tol)]
    else:
        expected = [(j, i) for i, j in _brute_force_pairs(td, tc, tol)]
    assert got == expected and len(got) >= min(nc, nd) - 4
    counts = pairer.problems.counts
    assert counts["unpaired_color"] == len(tc) - len(got)
    assert counts["unpaired_depth"] == len(td) - len(got)


def test_pairer_counts_repeated_and_backward_timestamps():
    pairer = StreamPairer(10.0, 30, 30, Problems())
    for stream, t, n in [("depth", 0, 0), ("color", 1, 0), ("depth", 0, 1), ("depth", -5, 2)]:
        pairer.push(stream, t, n, n)
    pairer.end()
    assert pairer.pop()[:2] == (0, 0) and pairer.pop() is None
    assert pairer.problems.counts["duplicate_frame"] == 1
    assert pairer.problems.counts["non_monotonic_timestamp"] == 1


def test_bt601_colours_decode_to_their_rgb():
    # ITU-R BT.601 studio swing: black, white, 50 % grey, red, green, blue (Y, Cb, Cr)
    ycc = [(16, 128, 128), (235, 128, 128), (126, 128, 128), (81, 90, 240), (145, 54, 34),
           (41, 240, 110)]  # fmt: skip
    rgb = [(0, 0, 0), (255, 255, 255), (128, 128, 128), (255, 0, 0), (0, 255, 0), (0, 0, 255)]
    yuyv = np.array([[[y, u, y, v] for y, u, v in ycc]], np.uint8).reshape(1, -1)
    got = to_rgb(yuyv, "yuyv", 2 * len(ycc), 1)[0, ::2]
    np.testing.assert_allclose(got.astype(int), rgb, atol=2)
    uyvy = np.array([[[u, y, v, y] for y, u, v in ycc]], np.uint8).reshape(1, -1)
    np.testing.assert_array_equal(to_rgb(uyvy, "uyvy", 2 * len(ycc), 1)[0, ::2], got)
    px = np.array([[[10, 20, 30, 40]]], np.uint8)
    assert to_rgb(px, "bgra8", 1, 1)[0, 0].tolist() == [30, 20, 10]
    assert to_rgb(px[..., :3], "bgr8", 1, 1)[0, 0].tolist() == [30, 20, 10]
    assert to_rgb(px, "rgba8", 1, 1)[0, 0].tolist() == [10, 20, 30]
    with pytest.raises(DataError, match="not supported"):
        to_rgb(px, "mjpeg", 1, 1)


def test_old_manifests_read_as_unregistered_depth():
    cam = {"fps": 30.0, "color": COLOR_K.model_dump(), "depth": DEPTH_K.model_dump()}
    manifest = manifest_from_dict({"camera": cam})
    assert manifest.camera.depth_registered is False
    assert manifest_from_dict({"camera": {**cam, "depth_registered": True}}).camera.depth_registered


# --- recordings through librealsense --------------------------------------------------


def _color_pixels(j: int, fmt: str) -> np.ndarray:
    """Colour frame j in ``fmt``; its RGB is (j, 2j, 3) (YUYV: grey level from Y = 16 + j)."""
    h, w = COLOR_K.height, COLOR_K.width
    if fmt in ("yuyv", "uyvy"):
        quad = [16 + j, 128, 16 + j, 128] if fmt == "yuyv" else [128, 16 + j, 128, 16 + j]
        return np.tile(np.array(quad, np.uint8), (h, w // 2))
    rgb = np.array([j, 2 * j, 3], np.uint8)
    px = rgb[::-1] if fmt.startswith("bgr") else rgb
    if fmt.endswith("a8"):
        px = np.append(px, 255).astype(np.uint8)
    return np.tile(px, (h, w, 1))


def _color_index(rgb: np.ndarray, fmt: str) -> int:
    if fmt in ("yuyv", "uyvy"):
        return round(int(rgb[0, 0, 0]) * 256 / 298)  # Y = 16 + j: R = (298 j + 128) >> 8
    return int(rgb[0, 0, 0])


def _record(path, tc, td, fmt="rgb8", color_fps=30, depth_fps=15, scale=0.0001):
    from kerchief.sources.realsense_recording import StreamSpec, write_stream_recording

    depth = [
        (np.full((DEPTH_K.height, DEPTH_K.width), 2000 + i, np.uint16), t) for i, t in enumerate(td)
    ]
    color = [(_color_pixels(j, fmt), t) for j, t in enumerate(tc)]
    return write_stream_recording(
        path, color, depth, StreamSpec(COLOR_K, fmt, color_fps), StreamSpec(DEPTH_K, "z16", depth_fps),
        scale, serial="test-0001",
    )  # fmt: skip


def _first_color_frame(rs, path, decoder):
    """(raw bytes, decoder output) of a recording's first colour frame, via librealsense."""
    dev = rs.context().load_device(str(path))
    playback = dev.as_playback()
    playback.set_real_time(False)
    sensor = next(s for s in dev.query_sensors() if not s.is_depth_sensor())
    q = rs.frame_queue(4, keep_frames=True)
    sensor.open(sensor.get_stream_profiles())
    playback.pause()
    sensor.start(q)
    playback.resume()
    try:
        frame = q.wait_for_frame(5000)
        raw = np.asanyarray(frame.get_data()).copy()
        return raw, np.asanyarray(decoder.process(frame).get_data()).copy()
    finally:
        sensor.stop()
        sensor.close()


@pytest.mark.parametrize("fmt", ["rgb8", "bgr8", "rgba8", "bgra8", "yuyv", "uyvy"])
def test_streams_of_other_rates_sizes_formats_and_units_import(
    tmp_path, fmt, requires_pyrealsense2
):
    from kerchief.sources.realsense import RealSenseSource

    rng = np.random.default_rng(1)
    tc = list(5000 + np.arange(24) * 1000 / 30 + rng.uniform(-1, 1, 24))
    td = list(5004 + np.arange(12) * 1000 / 15 + rng.uniform(-1, 1, 12))
    path = _record(tmp_path / f"{fmt}.db3", tc, td, fmt)
    with RealSenseSource(file=path) as src:
        cam = src.camera()
        frames = list(src)
        problems = src.problems
    assert cam.depth_scale_m == pytest.approx(0.0001, rel=1e-5)  # the device's depth units
    assert (cam.color.width, cam.depth.width, cam.fps) == (64, 48, 15.0)
    assert cam.depth.fx == pytest.approx(40.0) and cam.color.fy == pytest.approx(60.5)
    assert cam.depth_registered is False and cam.serial == "test-0001"
    expected = _brute_force_pairs(td, tc, default_pair_tolerance_ms(30, 15))
    assert len(frames) == len(expected) == len(td)
    for f, (i, j) in zip(frames, expected, strict=True):
        assert f.depth.shape == (32, 48) and f.color.shape == (48, 64, 3)
        assert int(f.depth[0, 0]) == 2000 + i and f.device_t_ns == round(td[i] * 1e6)
        assert _color_index(f.color, fmt) == j
        if fmt not in ("yuyv", "uyvy"):
            assert f.color[0, 0].tolist() == [j, 2 * j, 3]
    assert problems.counts["unpaired_color"] == len(tc) - len(td)


def test_yuyv_decodes_as_librealsense_decodes_it(tmp_path, requires_pyrealsense2):
    from kerchief.sources.realsense_recording import StreamSpec, write_stream_recording

    rs = requires_pyrealsense2
    yuyv = np.random.default_rng(0).integers(0, 256, (COLOR_K.height, COLOR_K.width * 2), np.uint8)
    depth = np.full((DEPTH_K.height, DEPTH_K.width), 900, np.uint16)
    path = write_stream_recording(
        tmp_path / "yuyv.db3", [(yuyv, 0.0)], [(depth, 0.0)],
        StreamSpec(COLOR_K, "yuyv", 30), StreamSpec(DEPTH_K, "z16", 30), 0.001,
    )  # fmt: skip
    raw, ref = _first_color_frame(rs, path, rs.yuy_decoder())
    ours = to_rgb(raw, "yuyv", COLOR_K.width, COLOR_K.height)
    diff = np.abs(ours.astype(int) - ref)
    assert diff.max() <= 2 and diff.mean() < 1  # librealsense's SIMD path rounds coarser


def test_a_dropped_colour_frame_costs_one_depth_frame_not_the_alignment(
    tmp_path, requires_pyrealsense2
):
    from kerchief.sources.realsense import RealSenseSource

    td = [1000 + 33.3 * i for i in range(12)]
    tc = [t + 0.5 for i, t in enumerate(td) if i != 5]
    path = _record(tmp_path / "drop.db3", tc, td, color_fps=30, depth_fps=30)
    with RealSenseSource(file=path) as src:
        frames = list(src)
        assert src.problems.counts == {"unpaired_depth": 1}
    assert [int(f.depth[0, 0]) - 2000 for f in frames] == [i for i in range(12) if i != 5]
    assert [_color_index(f.color, "rgb8") for f in frames] == list(range(11))


def test_streams_that_never_meet_are_one_line_and_exit_2(tmp_path, capsys, requires_pyrealsense2):
    tc = [1000 + 33.3 * i for i in range(6)]
    td = [5000 + 66.7 * i for i in range(3)]
    path = _record(tmp_path / "apart.db3", tc, td)
    out = tmp_path / "S"
    assert main(["import", "realsense", str(path), "--out", str(out), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and not out.exists()
    assert "6 colour and 3 depth frames" in err and "--max-pair-gap-ms" in err
    gap = td[0] - tc[-1]
    assert f"{gap:.1f} ms" in err and "33.3 ms" in err
    # widened past the gap, the one frame that can pair does
    argv = ["import", "realsense", str(path), "--out", str(out), "--json"]
    assert main([*argv, "--max-pair-gap-ms", str(math.ceil(gap + 1))]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 1 and "unpaired_depth: 2 total" in result["problems"]
    # kerchief live opens the same source: the same line, exit 2, before any viewer starts
    live = ["live", "--camera", f"bag:{path}", "--can", "none", "--no-viewer", "--json"]
    assert main([*live, "--save", str(tmp_path / "live.rrd")]) == 2
    assert "no colour/depth frame pair" in capsys.readouterr().err
    sim = ["live", "--camera", "sim", "--save", str(tmp_path / "sim.rrd"), "--json"]
    assert main([*sim, "--max-pair-gap-ms", "50"]) == 2
    assert "--max-pair-gap-ms goes with" in capsys.readouterr().err


# --- the real D435 recording ----------------------------------------------------------


def test_real_d435_recording_says_why_it_does_not_pair(tmp_path, capsys, requires_pyrealsense2):
    """librealsense's D435 recording: 6 fps, 1 colour and 2 depth frames, 101.6 ms apart."""
    path = real_recording(D435_BAG, D435_BAG_SHA256)
    out = tmp_path / "S"
    assert main(["import", "realsense", str(path), "--out", str(out), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and not out.exists()
    for part in ("1 colour and 2 depth frames", "101.6 ms", "83.3 ms", "--max-pair-gap-ms"):
        assert part in err, err


def test_real_d435_recording_imports_with_a_wider_gap(tmp_path, capsys, requires_pyrealsense2):
    from kerchief.capture.session_reader import SessionReader

    rs = requires_pyrealsense2
    path = real_recording(D435_BAG, D435_BAG_SHA256)
    out = tmp_path / "S"
    argv = ["import", "realsense", str(path), "--out", str(out), "--json"]
    assert main([*argv, "--max-pair-gap-ms", "110"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 1 and result["problems"][-1] == "unpaired_depth: 1 total"
    reader = SessionReader(out)
    cam = reader.manifest.camera
    assert cam.model == "Intel RealSense D435" and cam.fps == 6.0 and not cam.depth_registered
    keys = ("width", "height", "fx", "fy", "cx", "cy")
    assert tuple(getattr(cam.depth, k) for k in keys) == pytest.approx(D435_DEPTH_K)
    assert tuple(getattr(cam.color, k) for k in keys) == pytest.approx(D435_COLOR_K)
    assert cam.depth_scale_m == pytest.approx(D435_DEPTH_SCALE_M)
    np.testing.assert_allclose(cam.depth_to_color.rotation, d435_rotation(), atol=1e-12)
    np.testing.assert_allclose(cam.depth_to_color.translation_m, D435_TRANSLATION_M, atol=1e-12)
    (frame,) = list(reader.frames())
    # lossless: the stored depth is the recording's first depth frame, bit for bit
    ctx = rs.context()
    dev = ctx.load_device(str(path))
    dev.as_playback().set_real_time(False)
    sensor = dev.first_depth_sensor()
    q = rs.frame_queue(4, keep_frames=True)
    sensor.open([p for p in sensor.get_stream_profiles() if p.stream_type() == rs.stream.depth])
    sensor.start(q)
    try:
        first = q.wait_for_frame(5000)
        raw = np.asanyarray(first.get_data()).copy()
        assert frame.device_t_ns == round(first.get_timestamp() * 1e6)
    finally:
        sensor.stop()
        sensor.close()
    np.testing.assert_array_equal(frame.depth, raw)
    assert (raw > 0).mean() > 0.5


def test_record_from_a_recording_with_can_none_writes_the_camera_alone(
    tmp_path, capsys, requires_pyrealsense2
):
    td = [1000 + 33.3 * i for i in range(4)]
    path = _record(tmp_path / "near.db3", [t + 0.5 for t in td], td, color_fps=30, depth_fps=30)
    out = tmp_path / "R"
    argv = ["record", "--camera", f"bag:{path}", "--can", "none", "--out", str(out), "--quiet"]
    assert main([*argv, "--json"]) == 0
    recorded = json.loads(capsys.readouterr().out)
    assert recorded["frames"] == 4 and recorded["can_messages"] == 0
    assert not (out / "can.blf").exists()
    # the twin simulates its own bus: --can none does not go with it
    assert main(["record", "--camera", "sim", "--can", "none", "--out", str(tmp_path / "T")]) == 2
    assert "go together" in capsys.readouterr().err
