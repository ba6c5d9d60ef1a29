"""Property: no strategy parameters, however absurd, make the controller leave the limits."""

import math
from importlib import resources

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kerchief.control.axis_sweep import make_wrist_strategy
from kerchief.control.closed_loop import run_closed_loop
from kerchief.control.controller import ControllerConfig
from kerchief.control.kinematics import joints_from_motor_revolutions
from kerchief.control.limits import MotorRateLimiter, WristLimits
from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

DB = cantools.database.load_string(
    resources.files("kerchief.control").joinpath("wrist.dbc").read_text(), database_format="dbc"
)
SET_INPUT_POS = DB.get_message_by_name("Set_Input_Pos")
LIMITS = WristLimits(
    beta_max_deg=50, tendon_travel_m=0.015, motor_velocity_rev_s=8, motor_accel_rev_s2=400
)
GEOMETRY = WristGeometry()
RATE_HZ = 500.0


def radius(open_at_zero=False):
    return st.floats(0.0, 1.0, exclude_min=open_at_zero)


def speed(open_at_zero=False):
    return st.floats(0.0, 50.0, exclude_min=open_at_zero)


STRATEGY_PARAMS = st.one_of(
    st.tuples(
        st.just("accel"),
        st.fixed_dictionaries(
            {
                "r0_m": radius(),
                "rt_m": radius(True),
                "v0_rev_s": speed(),
                "vt_rev_s": speed(True),
                "tk_s": st.floats(1e-3, 5.0),
            }
        ),
    ),
    st.tuples(
        st.just("throw"),
        st.fixed_dictionaries(
            {
                "r0_m": radius(),
                "rt_m": radius(True),
                "vt_rev_s": speed(True),
                "tk_s": st.floats(1e-3, 5.0),
            }
        ),
    ),
    st.tuples(
        st.just("inject"),
        st.fixed_dictionaries(
            {
                "r_m": radius(True),
                "vt_rev_s": speed(True),
                "modulation": st.floats(0, 1),
                "freq_hz": st.floats(0.01, 100, exclude_min=True),
            }
        ),
    ),
    st.tuples(
        st.just("axis-sweep"),
        st.fixed_dictionaries(
            {
                "beta_deg": st.floats(0, 90, exclude_min=True),
                "alpha_rate_rad_s": st.floats(0.001, 300.0),
            }
        ),
    ),
)


def motor_commands(messages, node):
    fid = node << 5 | 0x0C
    rows = [SET_INPUT_POS.decode(m.data) for m in messages if m.arbitration_id == fid]
    return np.array([r["Input_Pos"] for r in rows]), np.array([r["Vel_FF"] for r in rows])


def assert_within_limits(pos, vel, limits, dt):
    travel = limits.tendon_travel_m / (2 * math.pi * GEOMETRY.spool_radius_m)
    ulp = 2.0**-23 * travel  # Input_Pos is a float32 on the wire
    assert np.all(np.abs(pos) <= travel + ulp)
    p = np.concatenate([[0.0, 0.0], pos])  # the wrist starts at rest at the zero pose
    v = np.diff(p) / dt
    assert np.all(np.abs(v) <= limits.motor_velocity_rev_s * (1 + 1e-9) + 2 * ulp / dt)
    assert np.all(
        np.abs(np.diff(v)) / dt <= limits.motor_accel_rev_s2 * (1 + 1e-9) + 4 * ulp / dt**2
    )
    assert np.all(np.abs(vel) <= limits.motor_velocity_rev_s + 1e-3)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(STRATEGY_PARAMS, st.sampled_from([0.0, 0.05]), st.integers(0, 3))
def test_no_strategy_makes_the_controller_leave_the_limits(named, approach_s, seed):
    name, params = named
    strategy = make_wrist_strategy(name, **params)
    cfg = ControllerConfig(approach_s=approach_s, steady_window_max_s=0.1, steady_check_every=5)
    result = run_closed_loop(
        strategy, 0.3, limits=LIMITS, controller_config=cfg, seed=seed, keep_messages=True
    )
    assert result.safety_stop is None
    p1, v1 = motor_commands(result.messages, 1)
    p2, v2 = motor_commands(result.messages, 2)
    assert len(p1) == len(p2) > 100
    for pos, vel in ((p1, v1), (p2, v2)):
        assert_within_limits(pos, vel, LIMITS, 1 / RATE_HZ)
    _, beta = joints_from_motor_revolutions(p1, p2, GEOMETRY)
    assert np.all(beta <= math.radians(LIMITS.beta_max_deg) + 1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=200), st.floats(0.1, 50), st.floats(1, 1e4)
)
def test_rate_limiter_keeps_every_limit_for_any_targets(targets, v_max, a_max):
    dt = 0.002
    m = MotorRateLimiter(-0.3, 0.3, v_max, a_max)
    m.reset(0.0)
    out = []
    for target in targets:
        hits = set()
        p, _ = m.step(target, dt, hits)
        out.append(p)
    p = np.concatenate([[0.0, 0.0], out])
    v = np.diff(p) / dt
    assert np.all(np.abs(p) <= 0.3 + 1e-12)
    assert np.all(np.abs(v) <= v_max * (1 + 1e-9))
    assert np.all(np.abs(np.diff(v)) <= a_max * dt * (1 + 1e-6) + 1e-9)


WILD = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["accel", "throw", "inject", "axis-sweep"]), st.data())
def test_absurd_parameters_are_refused_naming_the_parameter_or_accepted_valid(name, data):
    from dataclasses import fields

    from kerchief.control.axis_sweep import WRIST_STRATEGIES

    names = [f.name for f in fields(WRIST_STRATEGIES[name])]
    params = {n: data.draw(WILD, label=n) for n in data.draw(st.sets(st.sampled_from(names)))}
    try:
        make_wrist_strategy(name, **params)
    except ConfigError as exc:
        assert any(n in str(exc) for n in params), str(exc)


def test_clamps_are_counted():
    strategy = make_wrist_strategy("accel", rt_m=0.9, vt_rev_s=40, tk_s=0.05)
    result = run_closed_loop(
        strategy, 0.3, limits=LIMITS, controller_config=ControllerConfig(approach_s=0)
    )
    assert result.clamped > 0
    assert result.clamp_counts["joint_range"] > 0
    assert result.clamp_counts["motor_velocity"] + result.clamp_counts["motor_acceleration"] > 0


@pytest.mark.parametrize(
    "name,param,value",
    [
        ("accel", "rt_m", 5.0),
        ("accel", "vt_rev_s", float("inf")),
        ("throw", "tk_s", -1.0),
        ("inject", "freq_hz", 0.0),
        ("axis-sweep", "beta_deg", 120.0),
        ("axis-sweep", "alpha_rate_rad_s", float("nan")),
    ],
)
def test_invalid_strategy_parameters_are_refused_by_name(name, param, value):
    with pytest.raises(ConfigError, match=param):
        make_wrist_strategy(name, **{param: value})


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"beta_max_deg": 95}, "beta_max_deg"),
        ({"motor_velocity_rev_s": 100}, "motor_velocity_rev_s"),
        ({"motor_accel_rev_s2": -1}, "motor_accel_rev_s2"),
        ({"tendon_travel_m": 0}, "tendon_travel_m"),
    ],
)
def test_invalid_limits_are_refused_by_name(kwargs, name):
    with pytest.raises(ConfigError, match=name):
        WristLimits(**kwargs)


def test_tendon_box_must_fit_inside_the_joint_range():
    with pytest.raises(ConfigError, match="tendon_travel_m"):
        WristLimits(beta_max_deg=20, tendon_travel_m=0.02).check_against(GEOMETRY)
