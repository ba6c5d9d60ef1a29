"""``kerchief live --camera realsense --playback FILE``: a recording through the device path.

The recording is made with pyrealsense2's software device from the real D435 frames; the
live path (``rs.pipeline`` on ``enable_device_from_file``, real time on) must deliver the
very frames ``import realsense`` reads from the file, and count every frame it lost.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from kerchief.capture.manifest import ExtrinsicsModel, IntrinsicsModel
from kerchief.capture.session_reader import SessionReader
from kerchief.cli import main
from realsense_samples import D435_BAG, D435_BAG_SHA256, real_recording

FRAMES = 30


@pytest.fixture
def d435_recording(tmp_path, requires_pyrealsense2):
    """30 frames at 30 fps of the real D435 pair (shifted a column per frame), as a .db3:
    one second of playback."""
    from kerchief.sources.realsense import RealSenseSource
    from kerchief.sources.realsense_recording import StreamSpec, write_stream_recording
    from realsense_samples import (
        D435_COLOR_K,
        D435_DEPTH_K,
        D435_DEPTH_SCALE_M,
        D435_TRANSLATION_M,
        d435_rotation,
    )

    with RealSenseSource(file=real_recording(D435_BAG, D435_BAG_SHA256), max_pair_gap_ms=150) as s:
        (pair,) = list(s)
    k = [IntrinsicsModel(**dict(zip(("width", "height", "fx", "fy", "cx", "cy"), v, strict=True)))
         for v in (D435_COLOR_K, D435_DEPTH_K)]  # fmt: skip
    ts = [1000.0 + i * 1000.0 / 30 for i in range(FRAMES)]
    path = write_stream_recording(
        tmp_path / "d435.db3",
        [(np.roll(pair.color, i, axis=1), t) for i, t in enumerate(ts)],
        [(np.roll(pair.depth, i, axis=1), t) for i, t in enumerate(ts)],
        StreamSpec(k[0], "rgb8"), StreamSpec(k[1], "z16"), D435_DEPTH_SCALE_M,
        ExtrinsicsModel(rotation=d435_rotation().tolist(), translation_m=list(D435_TRANSLATION_M)),
    )  # fmt: skip
    return path


def test_playback_delivers_the_imported_frames_and_counts_drops(tmp_path, capsys, d435_recording):
    from kerchief.sources.realsense import RealSenseSource

    rec = tmp_path / "live"
    argv = ["live", "--camera", "realsense", "--playback", str(d435_recording), "--can", "none",
            "--record", str(rec), "--save", str(tmp_path / "l.rrd"), "--no-viewer", "--json",
            "--queue-size", "64"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    with RealSenseSource(file=d435_recording) as imported:
        truth = {f.device_t_ns: f for f in imported}
    assert len(truth) == FRAMES
    got = list(SessionReader(rec).frames())
    assert got and result["frames_in"] == len(got)
    # playback waits for the first read; from the first frame delivered on, every frame of
    # the file is either delivered or counted as dropped (the stage cannot keep up with 30
    # fps here, so read_latest drops)
    first = sorted(truth).index(got[0].device_t_ns)
    # librealsense's pipeline may drop frame 0 (DESIGN.md), and on a loaded machine a few
    # more before the first read: those are librealsense's, not counted by kerchief
    assert first <= 3
    assert len(got) + result["camera_dropped_frames"] == FRAMES - first
    for f in got:
        t = truth[f.device_t_ns]  # the same frame, pixel for pixel, as import realsense gives
        assert np.array_equal(f.color, t.color) and np.array_equal(f.depth, t.depth)
    assert result["frames_logged"] + result["dropped_frames"] == result["frames_in"]


def test_a_slow_reader_loses_frames_and_they_are_counted(d435_recording):
    """Real time: a reader at a third of the file's rate gets about a third of its frames."""
    import time

    from kerchief.sources.realsense import RealSenseSource

    got = []
    with RealSenseSource(playback=d435_recording) as source:
        while (frame := source.read_latest(timeout_s=1.0)) is not None:
            got.append(frame.device_t_ns)
            time.sleep(0.1)
        dropped = source.dropped_frames
    first = sorted(got)[0]
    assert got == sorted(got) and dropped > FRAMES // 3
    assert len(got) + dropped == FRAMES - round((first / 1e6 - 1000.0) * 30 / 1000)


def test_playback_needs_the_realsense_camera(tmp_path, capsys, d435_recording):
    argv = ["live", "--camera", "sim", "--playback", str(d435_recording), "--no-viewer",
            "--save", str(tmp_path / "x.rrd")]  # fmt: skip
    assert main(argv) == 2
    assert "--playback FILE goes with --camera realsense" in capsys.readouterr().err
