"""``kerchief live --camera ... --can ...``: live sources (the timeline itself: tests/stage).

Truth is independent of the code under test: the twin's own ground truth (a second,
unpaced run with the same seed).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest

from kerchief.capture.can_io import BusReader
from kerchief.cli import main
from kerchief.control.kinematics import fingertip_position_m
from kerchief.sinks import rerun_layout as L
from kerchief.sinks.rerun_session import read_rrd, rrd_column, rrd_scalars
from kerchief.stage.timeline import SessionTimeline
from kerchief.twin.config import TwinConfig
from kerchief.twin.run import TwinRun
from kerchief.types import WristGeometry
from spin_messages import wrist_messages

DOCUMENTED = {
    L.CAMERA, L.RGB, L.DEPTH, L.MASK, L.WRIST_END, L.TIP_MEASURED, L.TIP_COMMANDED,
    L.CLOTH_SIM, L.UNFOLDING_MEASURED, L.UNFOLDING_SIMULATED, L.TRACKING_ERROR, L.STEADY_CV,
    L.DROPPED_LIVE, L.LATENCY,
}  # fmt: skip


@pytest.fixture(scope="module")
def twin_truth():
    """The twin's ground truth for seed 0, 2 s, run unpaced (same output as paced)."""
    steps = list(TwinRun("accel", 2.0, 0, TwinConfig()).steps())
    return steps


def test_live_twin_recording_reads_back_with_documented_entities(tmp_path, capsys, twin_truth):
    out = tmp_path / "live.rrd"
    # room for all 2 s of frames: on a loaded machine the stage falls behind yet logs every
    # frame the twin delivered (dropping to keep up is test_live_runner's subject)
    argv = ["live", "--camera", "sim", "--can", "sim", "--strategy", "accel", "--queue-size",
            "64", "--duration-s", "2", "--save", str(out), "--no-viewer", "--json"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["saved"] == str(out) and not result["interrupted"]
    assert result["encoder_rows"] > 500  # ~500 Hz encoder frames for 2 s
    chunks = read_rrd(out)
    assert set(chunks) >= DOCUMENTED, DOCUMENTED - set(chunks)
    measured = rrd_scalars(chunks[L.UNFOLDING_MEASURED])
    frames = list(measured.index)
    # every logged frame once, in order; frames in = logged + dropped to keep up
    assert frames == sorted(set(frames)) and len(frames) == result["frames_logged"]
    assert result["frames_in"] == result["frames_logged"] + result["dropped_frames"]
    assert result["frames_logged"] >= 10
    for path in (L.RGB, L.DEPTH, L.MASK):
        assert sum(c.num_rows for c in chunks[path] if not c.is_static) == len(frames), path
    truth = {s.truth["index"]: s.truth for s in twin_truth}
    assert set(frames) <= {i for i, t in truth.items() if t["delivered"]}
    true_unfolding = np.array([truth[i]["unfolding"] for i in frames])
    # the camera measures the twin's cloth: within a loose band of its true unfolding
    error = np.abs(measured.to_numpy() - true_unfolding)
    assert np.median(error) < 0.08 and error.max() < 0.2, error
    # the simulator on the commanded path predicts the twin's cloth (driven by the actual
    # path, which tracks the command to a few mm) closely at first; later one rollout of
    # the multistable model may settle elsewhere (sub-steps follow the frames processed)
    simulated = rrd_scalars(chunks[L.UNFOLDING_SIMULATED])
    # (a frame exposed before the first command, or after the last, has no prediction)
    assert list(simulated.index) == frames and np.isfinite(simulated.to_numpy()[1:-1]).all()
    early = np.array([truth[i]["exposure_t_ns"] - twin_truth[0].truth["exposure_t_ns"]
                      for i in frames]) < 1.0e9  # fmt: skip
    early &= np.isfinite(simulated.to_numpy())
    assert early.sum() >= 5
    np.testing.assert_allclose(simulated.to_numpy()[early], true_unfolding[early], atol=0.1)
    sim = rrd_column(chunks[L.CLOTH_SIM], "Points3D:positions")
    assert len(sim) >= len(frames) - 2 and len(sim["value"].iloc[0]) == 8
    error = rrd_scalars(chunks[L.TRACKING_ERROR]).to_numpy()
    # frame times are exposure times (arrival minus the calibrated latency): a frame
    # exposed before the first encoder frame has no wrist state yet, as in process
    known = np.isfinite(error)
    assert known[1:-1].all() and 0 < np.median(error[known]) < 10.0  # mm
    # the measured fingertip from the encoders is the twin's true one; its phase is compared
    # loosely: frame times are arrival-based (the exposure plus the minimum latency, as in
    # the batch clock fit), a few ms after the truth's exposure time at ~4 rev/s
    tip = rrd_column(chunks[L.TIP_MEASURED], "Points3D:positions")
    g = WristGeometry()
    for frame_index, value in zip(tip["frame"].iloc[::5], tip["value"].iloc[::5], strict=True):
        t = truth[int(frame_index)]
        true_tip = fingertip_position_m(t["alpha_rad"], t["beta_rad"], g)
        got = np.asarray(value[0])
        assert np.hypot(*got[:2]) == pytest.approx(np.hypot(*true_tip[:2]), abs=1e-3)
        assert got[2] == pytest.approx(true_tip[2], abs=1e-3)
        np.testing.assert_allclose(got, true_tip, atol=1e-2)
    latency = rrd_scalars(chunks[L.LATENCY]).to_numpy()
    assert len(latency) == len(frames) and (latency > 0).all()


def test_bus_reader_feeds_the_timeline_from_a_python_can_bus():
    channel = f"kerchief-live-test-{os.getpid()}"
    messages = wrist_messages(np.arange(0, 0.2, 0.002), time.time_ns())
    wrist, ended = SessionTimeline(), threading.Event()
    with can.Bus(interface="virtual", channel=channel) as rx, \
            can.Bus(interface="virtual", channel=channel) as tx:  # fmt: skip
        reader = BusReader(rx, on_batch=wrist.push_batch, on_end=ended.set).start()
        for msg in messages:
            tx.send(msg)
        deadline = time.monotonic() + 5.0
        while wrist.encoder_rows < len(messages) // 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        reader.stop()
    assert reader.error is None and wrist.encoder_rows == len(messages) // 2
    assert ended.is_set()  # the end of reading reaches the timeline
    assert wrist.stats.decoded == len(messages)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--camera", "sim", "--can", "nonsense"], "INTERFACE:CHANNEL"),
        (["--camera", "sim", "--can", "nosuchiface:x"], "unknown python-can interface"),
        (["--camera", "bag:/nonexistent/x.bag", "--can", "none"], "not found"),
        (["--camera", "webcam"], "use sim, realsense or bag:PATH"),
        (["--camera", "sim", "--can", "virtual:x"], "go together"),
        (["--camera", "realsense"], "needs --can"),
        (["--camera", "sim", "--duration-s", "-1"], "--duration-s"),
        (["--camera", "sim", "--strategy", "nope", "--duration-s", "1"], "nope"),
        (["--camera", "sim", "--replay", "x"], "either --replay"),
        ([], "either --replay"),
    ],
)
def test_bad_specs_give_one_line_and_exit_2(argv, message, tmp_path, capsys):
    code = main(["live", *argv, "--save", str(tmp_path / "x.rrd"), "--no-viewer"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and "\n" not in err, err
    assert not (tmp_path / "x.rrd").exists()


def test_realsense_without_a_camera_is_a_one_line_error(tmp_path, capsys, requires_pyrealsense2):
    rs = requires_pyrealsense2
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense camera is attached: the no-camera path cannot be tested")
    argv = ["live", "--camera", "realsense", "--can", "virtual:kerchief-none",
            "--save", str(tmp_path / "x.rrd"), "--no-viewer"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "RealSense" in err and "\n" not in err, err


def test_ctrl_c_stops_cleanly_and_finishes_the_recording(tmp_path):
    out = tmp_path / "live.rrd"
    cmd = [sys.executable, "-m", "kerchief.cli", "live", "--camera", "sim", "--can", "sim",
           "--save", str(out), "--no-viewer", "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # wait until frames are in the recording (its temp file holds image data), however
        # long a loaded machine takes, rather than a fixed couple of seconds
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            temps = list(tmp_path.glob(".live.rrd.*.tmp.rrd"))
            if temps and temps[0].stat().st_size > 200_000:  # several 640x480 frames
                break
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)
    assert result["interrupted"] and result["frames_logged"] > 0
    measured = rrd_scalars(read_rrd(out)[L.UNFOLDING_MEASURED])
    assert len(measured) == result["frames_logged"]
    assert not list(Path(tmp_path).glob("*.tmp.rrd"))


def test_realsense_recording_as_a_live_camera(tmp_path, capsys, twin_truth, requires_pyrealsense2):
    """``--camera bag:FILE``: the RealSense path (pyrealsense2 playback) end to end."""
    from kerchief.sources.realsense_recording import StreamSpec, write_stream_recording

    run = TwinRun("accel", 2.0, 0, TwinConfig())
    steps = [s for s in twin_truth[30:50] if s.frame is not None]
    cam = run.camera  # the twin's two sensors and their extrinsics, as a D435 records them
    rec = write_stream_recording(
        tmp_path / "rec.db3",
        [(s.frame.color, s.frame.device_t_ns / 1e6) for s in steps],
        [(s.frame.depth, s.frame.device_t_ns / 1e6) for s in steps],
        StreamSpec(cam.color, "rgb8"),
        StreamSpec(cam.depth, "z16"),
        cam.depth_scale_m,
        cam.depth_to_color,
    )
    out = tmp_path / "bag.rrd"
    argv = ["live", "--camera", f"bag:{rec}", "--can", "none", "--save", str(out),
            "--no-viewer", "--json", "--queue-size", "64"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["can"] == "none" and result["dropped_frames"] == 0
    chunks = read_rrd(out)
    measured = rrd_scalars(chunks[L.UNFOLDING_MEASURED])
    assert len(measured) == result["frames_logged"] >= len(steps) - 2  # playback may skip one
    truth = {round(s.frame.device_t_ns / 1e6, 3): s.truth["unfolding"] for s in steps}
    capture = rrd_column(chunks[L.UNFOLDING_MEASURED], "Scalars:scalars", "capture_time")
    t_ms = pd.to_datetime(capture["capture_time"]).astype("int64").to_numpy() / 1e6
    expected = [truth[round(t, 3)] for t in t_ms]
    np.testing.assert_allclose(measured.to_numpy(), expected, atol=0.15)
    # no CAN: no wrist, no prediction
    assert np.isnan(rrd_scalars(chunks[L.UNFOLDING_SIMULATED]).to_numpy()).all()
