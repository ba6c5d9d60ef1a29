"""``kerchief import rosbag``: ROS bags of real data in every layout equal other imports of it.

Truth is independent of the code under test: frames come from the real D435 recording read
through pyrealsense2 (``RealSenseSource``), CAN frames from a Vector ASC log read through
``kerchief import can`` (python-can's reader), and the bags are written by rosbags' own
writers. The public check: librealsense's own recording is itself a ROS 1 bag, and
``import rosbag`` of it must give what ``import realsense`` (librealsense) gives.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kerchief.capture.session_reader import SessionReader
from kerchief.cli import main
from kerchief.recording.record import (
    import_can,
    import_folder,
    import_realsense,
    import_rosbag,
    session_info,
)
from kerchief.sources.rosbag import RosbagSource
from realsense_samples import (
    D435_BAG,
    D435_BAG_SHA256,
    D435_COLOR_K,
    D435_DEPTH_K,
    D435_DEPTH_SCALE_M,
    D435_ROTATION_COLUMN_MAJOR,
    D435_TRANSLATION_M,
    d435_rotation,
    real_recording,
)
from rosbag_samples import LAYOUTS, BagContent, write_bag

pytest.importorskip("rosbags", reason="rosbags (kerchief[ros]) is needed to write test bags")
ROOT = Path(__file__).resolve().parents[2]
CAN_ASC = ROOT / "tests" / "data" / "can" / "logfile.asc"
FRAMES = 8
PERIOD_NS = 33_333_333


def _frames(source) -> list:
    with source:
        return list(source)


@pytest.fixture(scope="module")
def d435_pair():
    """The real D435 recording's colour/depth pair, as librealsense reads it."""
    from conftest import pyrealsense2_problem
    from kerchief.sources.realsense import RealSenseSource

    if pyrealsense2_problem():
        pytest.skip(pyrealsense2_problem())

    path = real_recording(D435_BAG, D435_BAG_SHA256)
    (frame,) = _frames(RealSenseSource(file=path, max_pair_gap_ms=150))
    return frame.color, frame.depth


@pytest.fixture(scope="module")
def can_log(tmp_path_factory):
    """logfile.asc's messages as `kerchief import can` stores them (an empty session's can.blf)."""
    d = tmp_path_factory.mktemp("canref")
    folder = d / "img"
    (folder / "rgb").mkdir(parents=True)
    session = d / "session"
    _folder_session(folder, session)
    import_can(session, CAN_ASC)
    # ROS FD frames (ros2_socketcan FdFrame) have no remote flag: the log's one FD remote
    # frame cannot travel through a bag
    return [m for m in SessionReader(session).can_messages() if not (m.is_fd and m.is_remote_frame)]


def _folder_session(folder: Path, session: Path) -> None:
    """A one-frame TUM-folder session to attach CAN to."""
    import cv2

    (folder / "depth").mkdir(exist_ok=True)
    cv2.imwrite(str(folder / "rgb" / "1.0.png"), np.zeros((4, 4, 3), np.uint8))
    cv2.imwrite(str(folder / "depth" / "1.0.png"), np.zeros((4, 4), np.uint16))
    (folder / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    (folder / "depth.txt").write_text("1.0 depth/1.0.png\n")
    import_folder(folder, session)


def _content(pair, can=(), **kw) -> BagContent:
    color, depth = pair
    t0 = int(can[0].timestamp * 1e9) if can else 1_000_000_000
    shifted = [
        (np.roll(color, 7 * i, axis=1), np.roll(depth, 7 * i, axis=1)) for i in range(FRAMES)
    ]
    return BagContent(
        color=[(c, t0 + i * PERIOD_NS) for i, (c, _) in enumerate(shifted)],
        depth=[(d, t0 + i * PERIOD_NS + 1_000_000) for i, (_, d) in enumerate(shifted)],
        color_k=D435_COLOR_K, depth_k=D435_DEPTH_K,
        rotation_column_major=D435_ROTATION_COLUMN_MAJOR, translation_m=D435_TRANSLATION_M,
        can=list(can), **kw,
    )  # fmt: skip


def _bag_path(tmp_path: Path, layout: str) -> Path:
    return tmp_path / ("in.bag" if layout == "ros1" else "in_bag")


def _same_can(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.arbitration_id, x.is_extended_id, x.is_remote_frame, x.is_error_frame) == (
            y.arbitration_id, y.is_extended_id, y.is_remote_frame, y.is_error_frame
        )  # fmt: skip
        assert (x.is_fd, x.dlc, bytes(x.data)) == (y.is_fd, y.dlc, bytes(y.data))
        assert x.timestamp == pytest.approx(y.timestamp, abs=1e-6)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_each_layout_equals_the_realsense_frames_and_the_can_log(
    tmp_path, layout, d435_pair, can_log
):
    content = _content(d435_pair, can_log)
    bag = write_bag(_bag_path(tmp_path, layout), layout, content)
    frames = _frames(RosbagSource(bag))
    assert len(frames) == FRAMES
    for f, (c, _tc), (d, td) in zip(frames, content.color, content.depth, strict=True):
        assert np.array_equal(f.color, c) and np.array_equal(f.depth, d)
        assert f.device_t_ns == td and f.t_ns == td + content.latency_ns
    out = import_rosbag(bag, tmp_path / "s")
    assert out["frames"] == FRAMES and out["can_messages"] == len(can_log)
    reader = SessionReader(tmp_path / "s")
    cam = reader.manifest.camera
    assert (
        cam.color.width,
        cam.color.height,
        cam.color.fx,
        cam.color.fy,
        cam.color.cx,
        cam.color.cy,
    ) == D435_COLOR_K
    assert (
        cam.depth.width,
        cam.depth.height,
        cam.depth.fx,
        cam.depth.fy,
        cam.depth.cx,
        cam.depth.cy,
    ) == D435_DEPTH_K
    assert np.allclose(cam.depth_to_color.rotation, d435_rotation(), atol=1e-12)
    assert cam.depth_to_color.translation_m == list(D435_TRANSLATION_M)
    assert cam.depth_scale_m == 0.001 and not cam.depth_registered
    assert cam.fps == pytest.approx(30.0, rel=1e-6)
    rows = list(reader.index_rows())
    assert [r.device_t_ns for r in rows] == [t for _, t in content.depth]
    _same_can(list(reader.can_messages()), can_log)
    clock = session_info(tmp_path / "s")["clock"]  # host = device + 3 ms, no drift
    assert abs(clock["offset_ms"]) == pytest.approx(content.latency_ns / 1e6, abs=1e-6)
    assert clock["drift_ppm"] == pytest.approx(0.0, abs=1e-3)
    assert out["can_unknown"] == len(can_log)  # logfile.asc holds none of the wrist's ids


def test_compressed_aligned_depth_is_registered_and_lossless(tmp_path, d435_pair):
    topic = "/camera/camera/aligned_depth_to_color/image_raw"
    content = _content(d435_pair, compressed=True, depth_topic=topic)
    content.depth_k = D435_COLOR_K  # realsense-ros: aligned depth has the colour camera_info
    bag = write_bag(tmp_path / "c_bag", "mcap", content)
    with RosbagSource(bag) as source:
        frames = list(source)
        assert source.camera().depth_registered
        assert source.camera().depth == source.camera().color
    assert source.chosen_topics["depth_topic"] == f"{topic}/compressedDepth"
    for f, (c, _), (d, _) in zip(frames, content.color, content.depth, strict=True):
        assert np.array_equal(f.color, c) and np.array_equal(f.depth, d)


def test_librealsense_recording_imports_as_import_realsense_does(tmp_path, requires_pyrealsense2):
    """A ROS 1 bag recorded by someone else: Intel's D435 unit-test recording."""
    path = real_recording(D435_BAG, D435_BAG_SHA256)
    ros = import_rosbag(path, tmp_path / "ros", max_pair_gap_ms=150)
    rs = import_realsense(path, tmp_path / "rs", max_pair_gap_ms=150)
    assert ros["frames"] == rs["frames"] == 1
    a, b = SessionReader(tmp_path / "ros"), SessionReader(tmp_path / "rs")
    (fa,), (fb,) = list(a.frames()), list(b.frames())
    assert np.array_equal(fa.color, fb.color) and np.array_equal(fa.depth, fb.depth)
    assert fa.device_t_ns == fb.device_t_ns
    ca, cb = a.manifest.camera, b.manifest.camera
    assert ca.color == cb.color and ca.depth == cb.depth
    assert ca.depth_scale_m == cb.depth_scale_m == D435_DEPTH_SCALE_M
    assert np.allclose(ca.depth_to_color.rotation, cb.depth_to_color.rotation, atol=1e-6)
    assert np.allclose(ca.depth_to_color.translation_m, cb.depth_to_color.translation_m, atol=1e-7)


# --- damage --------------------------------------------------------------------------------


def _refused(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    return err


@pytest.mark.parametrize("layout", LAYOUTS)
def test_truncated_bag_is_one_line_with_the_repair_tool(tmp_path, layout, d435_pair, capsys):
    """rosbags needs a bag's index (ROS 1) or summary (MCAP), sqlite3 its pages: a bag cut
    short is refused, naming the tools that rebuild it; nothing is written."""
    bag = write_bag(_bag_path(tmp_path, layout), layout, _content(d435_pair))
    (data_file,) = [bag] if layout == "ros1" else [*bag.glob("*.mcap"), *bag.glob("*.db3")]
    data = data_file.read_bytes()
    data_file.write_bytes(data[: len(data) * 3 // 4])
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s")])
    assert "unreadable ROS bag" in err and "reindex" in err
    assert not (tmp_path / "s").exists()


def test_damaged_messages_are_skipped_counted_and_named(tmp_path, d435_pair, can_log):
    """Two rows of a sqlite3 bag overwritten with garbage: one depth image, one CAN frame."""
    import sqlite3

    bag = write_bag(tmp_path / "d_bag", "sqlite3", _content(d435_pair, can_log))
    (db,) = bag.glob("*.db3")
    with sqlite3.connect(db) as con:
        ids = dict(con.execute("SELECT name, id FROM topics").fetchall())
        for topic, nth in (("/camera/camera/depth/image_rect_raw", 2), ("/from_can_bus", 0)):
            (row,) = con.execute(
                "SELECT id FROM messages WHERE topic_id = ? ORDER BY timestamp LIMIT 1 OFFSET ?",
                (ids[topic], nth),
            ).fetchall()
            con.execute("UPDATE messages SET data = x'00010000ff' WHERE id = ?", row)
    out = import_rosbag(bag, tmp_path / "s")
    assert out["frames"] == FRAMES - 1
    assert out["can_messages"] == len(can_log) - 1
    assert "corrupt_frame: 1 total" in out["problems"]
    assert "corrupt_can_frame: 1 total" in out["problems"]
    assert any("/camera/camera/depth/image_rect_raw message 2" in p for p in out["problems"])


def test_topic_without_messages_unknown_encoding_and_ambiguity_are_refused(
    tmp_path, d435_pair, capsys
):
    content = _content(
        d435_pair, color_encoding="bayer_rggb8", empty_topic="/camera/camera/infra1/image_rect_raw"
    )
    bag = write_bag(tmp_path / "b_bag", "sqlite3", content)
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s")])
    assert "no color image topic" in err and "bayer_rggb8" in err
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s"),
                            "--color-topic", "/camera/camera/color/image_raw"])  # fmt: skip
    assert "bayer_rggb8" in err and "not a supported color encoding" in err
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s"),
                            "--color-topic", "/nope"])  # fmt: skip
    assert "no image topic of that name" in err
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s"),
                            "--color-topic", "/camera/camera/infra1/image_rect_raw"])  # fmt: skip
    assert "has no messages" in err
    assert not (tmp_path / "s").exists()


def test_frame_of_another_size_is_skipped_and_named(tmp_path, d435_pair):
    content = _content(d435_pair)
    c, t = content.depth[3]
    content.depth[3] = (c[:240], t)  # half a frame
    bag = write_bag(tmp_path / "s_bag", "mcap", content)
    out = import_rosbag(bag, tmp_path / "s")
    assert out["frames"] == FRAMES - 1
    assert any(p == "frame_size: 1 total" for p in out["problems"])
    assert any("640x240" in p for p in out["problems"])


def test_several_depth_topics_need_depth_topic(tmp_path, d435_pair, capsys):
    aligned = "/camera/camera/aligned_depth_to_color/image_raw"
    bag = write_bag(tmp_path / "two_bag", "mcap", _content(d435_pair, second_depth_topic=aligned))
    err = _refused(capsys, ["import", "rosbag", str(bag), "--out", str(tmp_path / "s")])
    assert "several depth topics" in err and aligned in err and "--depth-topic" in err
    argv = ["import", "rosbag", str(bag), "--out", str(tmp_path / "s"), "--depth-topic", aligned]
    assert main([*argv, "--json"]) == 0
    cam = SessionReader(tmp_path / "s").manifest.camera
    assert cam.depth_registered and cam.depth == cam.color
    # without its camera_info, the aligned topic's intrinsics would be a guess: refused
    content = _content(d435_pair, second_depth_topic=aligned, second_depth_info=False)
    bag2 = write_bag(tmp_path / "tie_bag", "mcap", content)
    err = _refused(capsys, [*argv[:2], str(bag2), "--out", str(tmp_path / "s2"), *argv[5:]])
    assert "equally near" in err and not (tmp_path / "s2").exists()
