"""Steady-state window, mean/CV and t90 on series with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kerchief.errors import DataError
from kerchief.metrics import detect_steady_state, mean_and_cv, stay_above, time_to_stay_above
from kerchief.metrics.series import median_of_few

FPS = 30
NS = 1_000_000_000


def timeline(duration_s: float) -> np.ndarray:
    return (np.arange(int(duration_s * FPS)) * (NS // FPS)).astype(np.int64)


def ramp_then_hold(t_ns, ramp_s=3.0, level=0.95, wobble=0.0, freq_hz=4.0):
    t = t_ns / NS
    v = np.minimum(t / ramp_s, 1.0) * level
    return v + wobble * np.sin(2 * np.pi * freq_hz * t)


def test_steady_window_starts_after_the_ramp():
    t = timeline(10)
    v = ramp_then_hold(t, wobble=0.005)
    s = detect_steady_state(t, v, window_s=1.0, tolerance=0.02)
    assert s.found
    start_s = s.start_t_ns / NS
    # rolling means inside the window must be within 0.02 of ~0.95: the ramp is
    # 0.02 below the hold level about 0.06 s before its end, plus the window length
    assert 3.0 <= start_s < 4.2
    assert s.end_index == t.size - 1
    assert s.mean == pytest.approx(0.95, abs=0.005)
    # CV of a sine of amplitude a on mean m is a / (m sqrt 2)
    assert s.cv == pytest.approx(0.005 / (0.95 * math.sqrt(2)), rel=0.25)


def test_oscillating_but_settled_series_is_steady_throughout():
    t = timeline(8)
    v = 0.23 + 0.05 * np.sin(2 * np.pi * 1.0 * t / NS)  # periodic injection, 1 Hz
    s = detect_steady_state(t, v, window_s=1.0, tolerance=0.02)
    assert s.found and abs(s.start_t_ns - NS) <= NS // FPS  # one window after the start
    assert s.mean == pytest.approx(0.23, abs=0.003)


def test_never_settling_series_has_no_steady_state():
    t = timeline(6)
    v = t / NS / 6.0  # a ramp to the end
    s = detect_steady_state(t, v, window_s=1.0, tolerance=0.02, min_duration_s=2.0)
    assert not s.found and math.isnan(s.mean)


def test_flagged_frames_are_ignored_not_zero():
    t = timeline(10)
    v = ramp_then_hold(t)
    v[200:260:3] = np.nan
    s = detect_steady_state(t, v)
    assert s.found and s.mean == pytest.approx(0.95, abs=1e-9)
    assert s.n_samples == np.count_nonzero(np.isfinite(v[s.start_index :]))


def test_mean_and_cv():
    mean, cv = mean_and_cv(np.array([1.0, 3.0, np.nan]))
    assert mean == 2.0 and cv == pytest.approx(0.5)
    assert all(math.isnan(x) for x in mean_and_cv(np.array([np.nan])))


def test_t90_is_first_time_after_which_it_stays_above():
    t = timeline(10)
    v = ramp_then_hold(t, ramp_s=4.0, level=1.0)
    v[int(5.0 * FPS)] = 0.85  # a dip after first crossing: t90 moves past it
    assert time_to_stay_above(t, v, 0.9) == pytest.approx(t[int(5.0 * FPS) + 1] / NS, abs=1e-12)
    v2 = ramp_then_hold(t, ramp_s=4.0, level=1.0)
    assert time_to_stay_above(t, v2, 0.9) == pytest.approx(3.6, abs=1.0 / FPS)
    assert time_to_stay_above(t, v2, 0.9, t0_ns=NS) == pytest.approx(2.6, abs=1.0 / FPS)
    assert math.isnan(time_to_stay_above(t, v2 * 0.5, 0.9))


def test_t90_that_has_not_held_the_minimum_hold_is_censored():
    t = timeline(10)  # samples 0 .. 10 s - 1 frame
    last_s = t[-1] / NS
    v = np.where(t / NS >= 9.73, 1.0, 0.5)  # crosses 90 % in the last 0.27 s
    late = stay_above(t, v, 0.9)
    assert math.isnan(late.t_s) and late.held_s == pytest.approx(last_s - 9.75, abs=1.0 / FPS)
    assert "9.7" in late.reason and "1 s hold" in late.reason
    # the same crossing with a shorter required hold, or one that holds long enough, counts
    assert stay_above(t, v, 0.9, min_hold_s=0.1).t_s == pytest.approx(9.75, abs=1.0 / FPS)
    v_early = np.where(t / NS >= last_s - 1.05, 1.0, 0.5)  # holds just over 1 s
    assert stay_above(t, v_early, 0.9).t_s == pytest.approx(last_s - 1.05, abs=1.0 / FPS)
    assert stay_above(t, v * 0.5, 0.9).reason == "never reached 90%"
    assert stay_above(t, np.full(t.shape, np.nan)).reason == "no usable samples"
    with pytest.raises(DataError):
        stay_above(t, v, 0.9, min_hold_s=-1.0)


@pytest.mark.parametrize(
    "t,v,needle",
    [
        (np.arange(3), np.arange(4.0), "equal length"),
        (np.arange(3.0), np.arange(3.0), "integer nanoseconds"),
        (np.array([0, 2, 1]), np.arange(3.0), "increasing"),
    ],
)
def test_bad_series_raise(t, v, needle):
    with pytest.raises(DataError, match=needle):
        detect_steady_state(t, v)


def test_median_of_few_integer_areas_is_numpys():
    """A track's recent mask areas (Python ints, odd and even counts): float(np.median)."""
    rng = np.random.default_rng(3)
    for n in range(1, 8):
        for _ in range(500):
            areas = [int(a) for a in rng.integers(0, 640 * 480, n)]
            assert median_of_few(areas) == float(np.median(areas))
