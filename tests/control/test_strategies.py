import math

import numpy as np
import pytest

from kerchief.control.strategies import (
    AccelRamp,
    DirectionalThrow,
    PeriodicInjection,
    make_strategy,
)
from kerchief.errors import ConfigError


def test_ramp_profile_matches_design_formulas():
    s = AccelRamp()
    assert s.radius_m(0.0) == pytest.approx(0.0125)
    assert s.radius_m(1.0) == pytest.approx(0.0125 + 0.0375 / 2)
    assert s.radius_m(5.0) == pytest.approx(0.05)
    # speed rises linearly from 1 to 4 rev/s over 2 s, then holds
    v = s.speed_rad_s(np.array([0.5, 1.0, 3.0])) / (2 * math.pi)
    np.testing.assert_allclose(v, [1.75, 2.5, 4.0], atol=1e-6)


def test_throw_and_injection_profiles():
    throw = DirectionalThrow()
    assert throw.radius_m(0.0) == pytest.approx(0.0125)
    assert throw.radius_m(2.0) == pytest.approx(0.05)
    inj = PeriodicInjection()
    v = inj.speed_rad_s(np.array([0.25, 0.75])) / (2 * math.pi)
    np.testing.assert_allclose(v, [4.0 * 1.3, 4.0 * 0.7], rtol=1e-6)
    assert inj.period_s == pytest.approx(1.0)


@pytest.mark.parametrize(
    "name,param,value",
    [
        ("accel", "tk_s", 0.0),
        ("accel", "rt_m", float("nan")),
        ("throw", "vt_rev_s", -1.0),
        ("inject", "modulation", 2.0),
    ],
)
def test_invalid_parameters_are_refused_by_name(name, param, value):
    with pytest.raises(ConfigError, match=param):
        make_strategy(name, **{param: value})


def test_unknown_strategy_and_parameter():
    with pytest.raises(ConfigError, match="unknown strategy"):
        make_strategy("spiral")
    with pytest.raises(ConfigError, match="speed"):
        make_strategy("accel", speed=3)
