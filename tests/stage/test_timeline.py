"""The session timeline: CAN fed message by message, a causal clock, the incremental sim.

Truth is independent of the code under test: the batch CAN decoder
(:func:`decode_wrist_log`) on the same messages, numpy's interpolation, the whole-session
clock fit, and one batch rollout of the simulator on the same commanded path.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from kerchief.capture.clock import RunningClock, fit_clock
from kerchief.control.bulk_decode import decode_columns
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.wrist_log import decode_wrist_log, reference_at
from kerchief.errors import ConfigError
from kerchief.sim import SampledDrive, SimParams, rollout
from kerchief.stage.simulate import IncrementalSimulator
from kerchief.stage.timeline import WRIST_GAP, WRIST_LATE, SessionTimeline, replay_can
from kerchief.twin.config import TwinConfig
from kerchief.twin.run import TwinRun
from kerchief.types import WristGeometry
from spin_messages import wrist_messages

T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def twin_messages():
    steps = TwinRun("accel", 1.0, 0, TwinConfig()).steps()
    return [m for s in steps for m in s.can_messages]


def _angle_close(a, b, atol=1e-9):
    return abs(math.remainder(a - b, 2 * math.pi)) <= atol


def test_rows_and_interpolation_match_the_batch_decoder(twin_messages):
    timeline = SessionTimeline()
    for msg in twin_messages:
        timeline.push_can(msg)
    batch = decode_wrist_log(twin_messages)
    c = batch.columns
    assert timeline.encoder_rows == len(batch) > 100
    assert timeline.stats.decoded == batch.stats.decoded
    for row in range(5, len(batch) - 5, 37):
        t = int(c["t_ns"][row])
        values, flags = timeline.signals_at(t)
        assert flags == []
        assert values["joint_2_rad"] == c["joint_2"][row]
        assert values["motor_pos_1_rev"] == c["motor_pos_1"][row]
        assert values["meas_beta_rad"] == pytest.approx(c["meas_beta"][row], abs=1e-12)
        assert _angle_close(values["meas_alpha_rad"], c["meas_alpha"][row])
        # the command between reference frames, as the batch statistics interpolate it
        ref_a, ref_b = reference_at(batch, np.array([t]))
        assert _angle_close(values["cmd_alpha_rad"], ref_a[0])
        assert values["cmd_beta_rad"] == pytest.approx(ref_b[0], abs=1e-12)
        # half-way to the next row: numpy's linear interpolation
        t_mid = (t + int(c["t_ns"][row + 1])) // 2
        mid, _ = timeline.signals_at(t_mid)
        want = np.interp(t_mid - t, c["t_ns"][row : row + 2] - t, c["joint_2"][row : row + 2])
        assert mid["joint_2_rad"] == pytest.approx(want, abs=1e-12)
        tip = fingertip_position_m(values["meas_alpha_rad"], values["meas_beta_rad"])
        assert values["meas_tip_z_m"] == pytest.approx(tip[2], abs=1e-15)
    # after the last row: the later sample never came, named in the flags
    late, flags = timeline.signals_at(int(c["t_ns"][-1]) + 1_000_000)
    assert math.isnan(late["meas_beta_rad"]) and flags == [WRIST_LATE]
    assert timeline.flag_counts[WRIST_LATE] == 1
    # before the bus said anything: nothing known, nothing missing
    before, flags = timeline.signals_at(round(twin_messages[0].timestamp * 1e9) - 1)
    assert math.isnan(before["meas_beta_rad"]) and flags == []


def test_a_gap_in_the_log_is_not_bridged():
    rows = np.concatenate([np.arange(0, 0.1, 0.002), np.arange(0.35, 0.5, 0.002)])
    timeline = SessionTimeline()
    for msg in wrist_messages(rows, T0_NS):
        timeline.push_can(msg)
    # the next row within the wait, but the two rows too far apart
    values, flags = timeline.signals_at(T0_NS + 300_000_000)
    assert math.isnan(values["joint_1_rad"]) and flags == [WRIST_GAP]
    # the next row beyond the wait: live would not have had it (late takes precedence)
    values, flags = timeline.signals_at(T0_NS + 150_000_000)
    assert math.isnan(values["joint_1_rad"]) and flags == [WRIST_LATE]
    values, flags = timeline.signals_at(T0_NS + 400_000_000)
    assert math.isfinite(values["joint_1_rad"]) and flags == []


def test_replaying_a_log_gives_what_pushing_it_live_gives(twin_messages):
    live = SessionTimeline()
    live.sim = IncrementalSimulator(live, SimParams(), seed=2, ensemble=2)
    replay = SessionTimeline()
    replay.sim = IncrementalSimulator(replay, SimParams(), seed=2, ensemble=2)
    pull = replay_can(replay, decode_columns(replay.protocol, twin_messages))
    t_first = round(twin_messages[0].timestamp * 1e9)
    frames = [t_first + k * 33_333_333 for k in range(1, 25)]
    sent = 0
    for t in frames:  # live: CAN up to a little after the frame has arrived
        while sent < len(twin_messages) and twin_messages[sent].timestamp * 1e9 < t + 8e6:
            live.push_can(twin_messages[sent])
            sent += 1
        assert live.wait_for(t, 0.0) or sent == len(twin_messages)
        pull(t)
        a, b = live.signals_at(t), replay.signals_at(t)
        assert a[1] == b[1]
        np.testing.assert_array_equal(list(a[0].values()), list(b[0].values()))
        sa, sb = live.simulated_at(t), replay.simulated_at(t)
        assert sa[0] == sb[0] and np.array_equal(sa[1], sb[1])
    # the replay read only as far as the frames needed
    assert replay._newest_msg_ns < round(twin_messages[-1].timestamp * 1e9)


def test_live_waits_for_the_later_sample_and_gives_up_when_time_moves_on():
    timeline = SessionTimeline(wait_ns=50_000_000)
    messages = wrist_messages(np.arange(0, 0.1, 0.002), T0_NS)
    for msg in messages[:20]:
        timeline.push_can(msg)
    t = T0_NS + 30_000_000  # after the rows pushed so far
    assert not timeline.wait_for(t, 0.05)  # nothing came: the wall-clock bound
    pusher = threading.Timer(0.05, lambda: [timeline.push_can(m) for m in messages[20:]])
    pusher.start()
    started = time.monotonic()
    assert timeline.wait_for(t, 5.0) and time.monotonic() - started < 4.0
    pusher.join()
    # a frame exposed well after the wait, while no sample came: it will not come
    silent = SessionTimeline(wait_ns=50_000_000)
    silent.push_can(messages[1])
    silent.frame_time_ns(7, T0_NS + 10**9, T0_NS + 10**9)
    assert silent.wait_for(T0_NS + 10_000_000, 5.0)
    with pytest.raises(ConfigError, match="wait"):
        SessionTimeline(wait_ns=-1)


def test_incremental_simulator_equals_one_batch_rollout():
    """Advanced frame by frame as commands arrive, the cloth follows the same trajectory
    as one rollout of the whole commanded path."""
    messages = wrist_messages(np.arange(0, 1.2, 0.002), T0_NS)
    timeline = SessionTimeline(retention_ns=50_000_000)  # the simulator needs recent rows only
    params = SimParams()
    sim = IncrementalSimulator(timeline, params, seed=3, ensemble=1)
    frame_s = 0.025  # 30 sub-steps of 1/1200 s
    got, sent = {}, 0
    for k in range(int(1.0 / frame_s) + 1):
        t_frame = k * frame_s
        while sent < len(messages) and messages[sent].timestamp <= (T0_NS / 1e9 + t_frame + 0.01):
            timeline.push_can(messages[sent])  # CAN arrives a little ahead of the frame
            sent += 1
        assert sim.advance_to(T0_NS + round(t_frame * 1e9))
        got[k] = (sim.positions_m, sim.unfolding())
    ref_frames = decode_wrist_log(messages).reference
    tip = fingertip_position_m(ref_frames["cmd_alpha"], ref_frames["cmd_beta"])
    tip[:, 2] -= WristGeometry().d_m + WristGeometry().fingertip_offset_m
    drive = SampledDrive.from_arrays(ref_frames["t_ns"], tip, time_unit="ns")
    ref = rollout(params, drive, 1.0, seed=3, record_hz=1 / frame_s, noise=False)
    assert len(ref.t_s) == len(got)
    for k, (pos, unfolding) in got.items():
        np.testing.assert_allclose(pos, ref.positions_m[k], atol=1e-9)
        assert unfolding == pytest.approx(ref.unfolding[k], abs=1e-9)
    assert ref.unfolding[-1] != pytest.approx(ref.unfolding[0], abs=0.01)  # it did move


def test_no_prediction_before_the_first_command():
    sim = IncrementalSimulator(SessionTimeline())
    assert not sim.advance_to(10**18) and math.isnan(sim.unfolding())
    assert sim.positions_m is None and sim.final_unfolding() == []


def test_ensemble_predicts_the_median_of_its_members():
    """ensemble=N runs the seeds the batch pipeline uses and predicts their median."""
    timeline = SessionTimeline()
    for msg in wrist_messages(np.arange(0, 1.0, 0.002), T0_NS):
        timeline.push_can(msg)
    ens = IncrementalSimulator(timeline, seed=1, ensemble=4)
    members = [IncrementalSimulator(timeline, seed=s, ensemble=1) for s in (4, 5, 6, 7)]
    assert ens.seeds == [4, 5, 6, 7]
    for t_s in (0.2, 0.5, 0.9):
        t_ns = T0_NS + round(t_s * 1e9)
        assert ens.advance_to(t_ns) and all(m.advance_to(t_ns) for m in members)
        values = [m.unfolding() for m in members]
        assert ens.unfolding() == pytest.approx(float(np.median(values)), abs=1e-12)
        assert any(np.array_equal(ens.positions_m, m.positions_m) for m in members)
    assert len(ens.final_unfolding()) == 4
    with pytest.raises(ConfigError, match="ensemble"):
        IncrementalSimulator(timeline, ensemble=0)


def test_running_clock_is_the_envelope_fit_of_the_frames_so_far():
    rng = np.random.default_rng(4)
    n = 200
    device = 5_000_000 + np.arange(n, dtype=np.int64) * 33_333_333
    drift = 1 + 40e-6  # the camera clock 40 ppm slow
    delay = rng.exponential(2e6, n).astype(np.int64) + 1_500_000
    host = 10**15 + np.round((device - device[0]) * drift).astype(np.int64) + delay
    clock = RunningClock()
    times = [clock.host_ns(int(d), int(h)) for d, h in zip(device, host, strict=True)]
    assert all(t <= h for t, h in zip(times, host, strict=True))  # never after the arrival
    for k in (10, 60, n):  # each frame: the batch fit of the frames up to it, at that frame
        fit = fit_clock(device[:k], host[:k])
        assert abs(times[k - 1] - int(fit.to_host_ns(device[k - 1]))) <= 2
    assert clock.host_ns(None, 123) == 123 and clock.arrival_frames == 1
