import math

import numpy as np
import pytest

from kerchief.control.axis_sweep import make_wrist_strategy
from kerchief.control.closed_loop import run_closed_loop
from kerchief.control.controller import ControllerConfig, HierarchicalController
from kerchief.control.protocol import WristProtocol
from kerchief.control.simulated_wrist import WristDynamics
from kerchief.control.wrist_log import decode_wrist_log_file
from kerchief.errors import ConfigError


@pytest.fixture(scope="module")
def accel_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "out.blf"
    # the default wrist is hardware-like (friction, backlash: ~2.9 mm RMSE, the radius rippling
    # ~10 %), which a 5 % steady band never accepts; 12 % lets the switch be tested on it
    cfg = ControllerConfig(steady_tolerance=0.12)
    return run_closed_loop(
        make_wrist_strategy("accel"), 4.0, controller_config=cfg, log_path=path, keep_messages=True
    )


def test_accel_run_tracks_and_switches_to_the_low_level(accel_run):
    r = accel_run
    assert r.safety_stop is None
    # each encoder frame crosses the bus (latency + jitter < one cycle) and is read one cycle
    # later, so the last one is still in flight; the first frame's cycle only waits
    assert r.encoder_frames == r.cycles - 1
    assert r.commands_sent == 2 * (r.encoder_frames - 1)
    # steady only after the ramp (approach 0.5 s + T_k 2 s) and a 2-period window
    assert 2.5 + 0.5 <= r.switched_to_low_level_s < 3.5
    assert r.tracking_rmse_mm < 5.0 and r.tracking_r2 > 0.99
    assert r.decode["unknown_frames"] == 0 and r.decode["wrong_length_frames"] == 0


def test_low_level_sends_two_quadrature_sinusoids(accel_run):
    c = accel_run.log.columns
    t = c["t_ns"] / 1e9
    late = t > accel_run.switched_to_low_level_s + 0.1
    n = (late.sum() // 125) * 125  # whole periods (4 rev/s at 500 Hz)
    t, m1, m2 = t[late][:n], c["motor_cmd_1"][late][:n], c["motor_cmd_2"][late][:n]
    m1, m2 = m1 - m1.mean(), m2 - m2.mean()  # the frozen static-offset correction
    amp = np.hypot(m1, m2)
    assert np.ptp(amp) < 0.01 * amp.mean()  # a circle in motor space: equal amplitudes
    phase = np.unwrap(np.arctan2(m1, m2))  # theta - alpha, falling at the spin speed
    slope = np.polyfit(t, phase, 1)[0]
    assert slope == pytest.approx(-2 * math.pi * 4.0, rel=1e-3)


def test_blf_log_decodes_to_the_same_wrist_log(accel_run):
    from_file = decode_wrist_log_file(accel_run.log_path)
    for name, col in accel_run.log.columns.items():
        np.testing.assert_allclose(from_file.columns[name], col, atol=1e-9, equal_nan=True)
    assert np.all(np.diff(from_file.columns["t_ns"]) > 0)


def test_runs_are_deterministic_for_a_seed():
    s = make_wrist_strategy("throw")
    a = run_closed_loop(s, 0.4, seed=3, keep_messages=True).messages
    b = run_closed_loop(s, 0.4, seed=3, keep_messages=True).messages
    c = run_closed_loop(s, 0.4, seed=4, keep_messages=True).messages
    assert [bytes(m.data) for m in a] == [bytes(m.data) for m in b]
    assert [m.timestamp for m in a] == [m.timestamp for m in b]
    assert [bytes(m.data) for m in a] != [bytes(m.data) for m in c]


def test_injection_never_switches_its_drive_is_not_a_constant_circle():
    r = run_closed_loop(make_wrist_strategy("inject"), 2.0)
    assert r.switched_to_low_level_s is None and r.safety_stop is None


def test_encoder_timeout_stops_the_wrist():
    dyn = WristDynamics(encoders_fail_after_s=0.5)
    r = run_closed_loop(make_wrist_strategy("accel"), 2.0, dynamics=dyn, keep_messages=True)
    assert r.safety_stop is not None and "no joint-encoder frame" in r.safety_stop
    assert 0.5 < r.duration_s <= 0.5 + 0.02 + 0.004
    proto = WristProtocol()
    idle = [proto.decode(m) for m in r.messages[-2:]]
    assert idle == [{"axis_request_1": 1.0}, {"axis_request_2": 1.0}]


def test_no_encoders_at_all_is_a_startup_stop():
    dyn = WristDynamics(encoders_fail_after_s=0.0)
    r = run_closed_loop(make_wrist_strategy("accel"), 2.0, dynamics=dyn)
    assert "no encoder frames within" in r.safety_stop
    assert r.commands_sent == 0


def test_dropped_encoder_frames_within_the_timeout_are_tolerated():
    dyn = WristDynamics(encoder_drop_probability=0.2)
    r = run_closed_loop(make_wrist_strategy("axis-sweep"), 1.0, dynamics=dyn, seed=1)
    assert r.safety_stop is None
    assert r.encoder_frames < r.cycles * 0.9


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match="rate_hz"):
        ControllerConfig(rate_hz=0)
    with pytest.raises(ConfigError, match="duration_s"):
        run_closed_loop(make_wrist_strategy("accel"), -1)
    with pytest.raises(ConfigError, match="strategy must be a Strategy"):
        HierarchicalController("accel", bus=None)
    with pytest.raises(ConfigError, match="encoder_drop_probability"):
        WristDynamics(encoder_drop_probability=1.5)
