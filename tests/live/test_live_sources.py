"""``kerchief live --camera ... --can ...``: live sources, incremental wrist decoding and sim.

Truth is independent of the code under test: the twin's own ground truth (a second,
unpaced run with the same seed), the batch CAN decoder, and one batch rollout of the
simulator on the same commanded path.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest

from kerchief.capture.can_io import BusReader
from kerchief.cli import main
from kerchief.control.kinematics import encoder_angles_rad, fingertip_position_m
from kerchief.control.protocol import WristProtocol
from kerchief.control.wrist_log import decode_wrist_log
from kerchief.errors import ConfigError
from kerchief.live.stage import OnlineClock
from kerchief.live.wrist import LiveSimulator, LiveWristState
from kerchief.sim import SampledDrive, SimParams, rollout
from kerchief.sinks import rerun_layout as L
from kerchief.sinks.rerun_session import read_rrd, rrd_column, rrd_scalars
from kerchief.twin.config import TwinConfig
from kerchief.twin.run import TwinRun
from kerchief.types import Frame, WristGeometry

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
    argv = ["live", "--camera", "sim", "--can", "sim", "--strategy", "accel",
            "--duration-s", "2", "--save", str(out), "--no-viewer", "--json"]  # fmt: skip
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
    assert list(simulated.index) == frames and np.isfinite(simulated.to_numpy()).all()
    early = np.array([truth[i]["exposure_t_ns"] - twin_truth[0].truth["exposure_t_ns"]
                      for i in frames]) < 1.0e9  # fmt: skip
    assert early.sum() >= 5
    np.testing.assert_allclose(simulated.to_numpy()[early], true_unfolding[early], atol=0.1)
    sim = rrd_column(chunks[L.CLOTH_SIM], "Points3D:positions")
    assert len(sim) == len(frames) and len(sim["value"].iloc[0]) == 8
    error = rrd_scalars(chunks[L.TRACKING_ERROR]).to_numpy()
    # frame times are exposure times (arrival minus the calibrated latency): a frame
    # exposed before the first encoder frame has no wrist state yet, as in process
    known = np.isfinite(error)
    assert known[1:].all() and 0 < np.median(error[known]) < 10.0  # mm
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


def test_wrist_state_matches_the_batch_decoder(twin_truth):
    """Pushed message by message, the state at each encoder row is the batch decoder's."""
    messages = [m for s in twin_truth[:30] for m in s.can_messages]
    batch = decode_wrist_log(messages)
    live = LiveWristState(history_rows=4096)
    columns = ("cmd_alpha", "cmd_beta", "meas_alpha", "meas_beta", "motor_pos_1", "joint_2")
    checked = 0
    for msg in messages:
        live.push(msg)
        if live.encoder_rows and live.encoder_rows % 40 == 0 and msg.arbitration_id == 0x310:
            row = live.encoder_rows - 1
            t = int(batch.columns["t_ns"][row])
            values = live.values_at(t)
            for col in columns:
                np.testing.assert_allclose(values[f"{col}_rad"] if "motor" not in col
                                           else values[f"{col}_rev"],
                                           batch.columns[col][row], atol=1e-12, err_msg=col)  # fmt: skip
            checked += 1
    assert checked >= 5 and live.encoder_rows == len(batch)
    assert live.stats.decoded == batch.stats.decoded
    # between rows: linear interpolation; long after the last row: nothing is known
    t_last = int(batch.columns["t_ns"][-1])
    assert math.isfinite(live.values_at(t_last + 50_000_000)["meas_beta_rad"])
    assert math.isnan(live.values_at(t_last + 200_000_000)["meas_beta_rad"])
    assert math.isnan(live.values_at(int(batch.columns["t_ns"][0]) - 1)["meas_beta_rad"])


def _wrist_messages(t_s: np.ndarray, t0_ns: int) -> list[can.Message]:
    """Commands and encoders of a ramped spin, as the controller and wrist send them."""
    proto = WristProtocol()
    out = []
    for t in t_s:
        alpha = 2 * math.pi * (1.0 * t + 1.5 * t * t)
        beta = math.radians(3.0 + 9.0 * min(t, 1.0))
        stamp = (t0_ns + round(t * 1e9)) / 1e9
        out.append(proto.encode({"cmd_alpha": math.remainder(alpha, 2 * math.pi),
                                 "cmd_beta": beta}, stamp))  # fmt: skip
        q1, q2 = encoder_angles_rad(alpha, beta)
        out.append(proto.encode({"joint_1": float(q1), "joint_2": float(q2)}, stamp))
    return out


def test_incremental_simulator_equals_one_batch_rollout():
    """Advanced frame by frame as commands arrive, the cloth follows the same trajectory
    as one rollout of the whole commanded path."""
    t0_ns = 1_700_000_000_000_000_000
    rows_s = np.arange(0, 1.2, 0.002)
    messages = _wrist_messages(rows_s, t0_ns)
    live = LiveWristState(history_rows=64)  # bounded: the simulator only needs recent rows
    params = SimParams()
    sim = LiveSimulator(live, params, seed=3)
    frame_s = 0.025  # 30 sub-steps of 1/1200 s
    got, sent = {}, 0
    for k in range(int(1.0 / frame_s) + 1):
        t_frame = k * frame_s
        while sent < len(messages) and messages[sent].timestamp <= (t0_ns / 1e9 + t_frame + 0.01):
            live.push(messages[sent])  # CAN arrives a little ahead of the camera frame
            sent += 1
        assert sim.advance_to(t0_ns + round(t_frame * 1e9))
        got[k] = (sim.positions_m, sim.unfolding())
    batch = decode_wrist_log(messages)
    tip = fingertip_position_m(batch.columns["cmd_alpha"], batch.columns["cmd_beta"])
    tip[:, 2] -= WristGeometry().d_m + WristGeometry().fingertip_offset_m
    drive = SampledDrive.from_arrays(batch.columns["t_ns"], tip, time_unit="ns")
    ref = rollout(params, drive, 1.0, seed=3, record_hz=1 / frame_s, noise=False)
    assert len(ref.t_s) == len(got)
    for k, (pos, unfolding) in got.items():
        np.testing.assert_allclose(pos, ref.positions_m[k], atol=1e-9)
        assert unfolding == pytest.approx(ref.unfolding[k], abs=1e-9)
    assert ref.unfolding[-1] != pytest.approx(ref.unfolding[0], abs=0.01)  # it did move


def test_no_prediction_before_the_first_command():
    sim = LiveSimulator(LiveWristState())
    assert not sim.advance_to(10**18) and math.isnan(sim.unfolding())
    assert sim.positions_m is None


def test_bus_reader_feeds_the_wrist_state_from_a_python_can_bus():
    channel = f"kerchief-live-test-{os.getpid()}"
    messages = _wrist_messages(np.arange(0, 0.2, 0.002), time.time_ns())
    wrist = LiveWristState()
    with can.Bus(interface="virtual", channel=channel) as rx, \
            can.Bus(interface="virtual", channel=channel) as tx:  # fmt: skip
        reader = BusReader(rx, on_message=wrist.push).start()
        for msg in messages:
            tx.send(msg)
        deadline = time.monotonic() + 5.0
        while wrist.encoder_rows < len(messages) // 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        reader.stop()
    assert reader.error is None and wrist.encoder_rows == len(messages) // 2
    assert wrist.stats.decoded == len(messages)


def test_online_clock_is_the_lower_envelope_of_arrival_delays():
    clock = OnlineClock()
    img, depth = np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.uint16)
    delays = [9, 3, 12, 2, 7]  # ms after exposure
    times = [
        clock.host_ns(
            Frame(i, 10**12 + i * 10**7 + d * 10**6, img, depth, device_t_ns=5 + i * 10**7)
        )  # fmt: skip
        for i, d in enumerate(delays)
    ]
    # each frame's time uses the smallest delay seen so far
    best = np.minimum.accumulate(delays)
    expected = [10**12 + i * 10**7 + b * 10**6 for i, b in enumerate(best)]
    assert times == expected
    assert clock.host_ns(Frame(9, 123, img, depth, device_t_ns=None)) == 123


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
        deadline = time.monotonic() + 30.0
        while not list(tmp_path.glob(".live.rrd.*.tmp.rrd")) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # some frames logged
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


def test_live_ensemble_predicts_the_median_of_its_members():
    """ensemble=N runs the seeds the batch pipeline uses and predicts their median."""
    t0_ns = 1_700_000_000_000_000_000
    live = LiveWristState()
    live.push_many(_wrist_messages(np.arange(0, 1.0, 0.002), t0_ns))
    ens = LiveSimulator(live, seed=1, ensemble=4)
    members = [LiveSimulator(live, seed=s) for s in (4, 5, 6, 7)]
    assert ens.seeds == [4, 5, 6, 7]
    for t_s in (0.2, 0.5, 0.9):
        t_ns = t0_ns + round(t_s * 1e9)
        assert ens.advance_to(t_ns) and all(m.advance_to(t_ns) for m in members)
        values = [m.unfolding() for m in members]
        assert ens.unfolding() == pytest.approx(float(np.median(values)), abs=1e-12)
        drawn = ens.positions_m
        assert any(np.array_equal(drawn, m.positions_m) for m in members)
    with pytest.raises(ConfigError, match="ensemble"):
        LiveSimulator(live, ensemble=0)
