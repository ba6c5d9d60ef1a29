import numpy as np
import pytest

from kerchief.capture.clock import fit_clock, frame_timing
from kerchief.errors import DataError
from kerchief.metrics.align import align_continuous, align_events


def _clock_data(seed, n=300, offset_ns=1_765_000_000_123_456_789, drift_ppm=40.0, fps=30.0):
    rng = np.random.default_rng(seed)
    device = 7_000_000_000 + np.arange(n, dtype=np.int64) * int(1e9 / fps)
    ideal = offset_ns + device[0] + np.round((device - device[0]) * (1 + drift_ppm * 1e-6))
    delay = rng.exponential(0.5e6, n)  # one-sided arrival delay, mean 0.5 ms (10 s at 30 fps)
    outliers = rng.choice(n, 4, replace=False)
    delay[outliers] += 40e6  # four frames 40 ms late
    host = ideal.astype(np.int64) + np.round(delay).astype(np.int64)
    return device, host, offset_ns, drift_ppm


@pytest.mark.parametrize("seed", range(5))
def test_envelope_fit_recovers_offset_and_drift(seed):
    device, host, offset_ns, drift_ppm = _clock_data(seed)
    fit = fit_clock(device, host)
    assert abs(fit.offset_ns - offset_ns) < 1e6  # within 1 ms
    assert abs(fit.drift_ppm - drift_ppm) < 10
    assert fit.n_outliers >= 4
    mapped = fit.to_host_ns(device)
    assert np.all(host - mapped >= -1e5)  # the envelope lies under (almost) every arrival


def test_least_squares_would_be_biased_by_the_delay():
    device, host, offset_ns, _ = _clock_data(0)
    trimmed = fit_clock(device, host, method="trimmed")
    envelope = fit_clock(device, host)
    assert abs(envelope.offset_ns - offset_ns) < abs(trimmed.offset_ns - offset_ns)


def test_exact_line_and_bad_input():
    device = np.arange(10, dtype=np.int64) * 1_000_000
    fit = fit_clock(device, device + 5_000_000 + device // 10_000)  # +100 ppm
    assert fit.offset_ns == 5_000_000
    assert fit.drift_ppm == pytest.approx(100.0, abs=1e-6)
    assert fit.residual_ms == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(DataError, match="at least 2"):
        fit_clock(device[:1], device[:1])
    with pytest.raises(DataError, match="equal length"):
        fit_clock(device, device[:-1])


def test_frame_timing_counts_drops_and_duplicates():
    period = 33_333_333
    idx = np.array([0, 1, 2, 5, 6, 6, 7, 9])  # 3,4 and 8 missing, 6 twice
    timing = frame_timing(idx * period, fps=30.0)
    assert timing.dropped_frames == 3
    assert timing.duplicated_frames == 1
    assert timing.gaps == [(2, 2), (6, 1)]


def test_align_continuous_interpolates_and_refuses_gaps():
    t = np.array([0, 10, 20, 100, 110], dtype=np.int64)
    v = np.column_stack([t * 2.0, -t * 1.0])
    frames = np.array([-5, 5, 15, 50, 105, 110, 200])
    out = align_continuous(t, v, frames, max_gap_ns=30)
    np.testing.assert_allclose(out[[1, 2, 4, 5], 0], [10, 30, 210, 220])
    np.testing.assert_allclose(out[[1, 2, 4, 5], 1], [-5, -15, -105, -110])
    assert np.isnan(out[[0, 3, 6]]).all()
    assert align_continuous(t, t * 1.0, frames).shape == (7,)


def test_align_events_nearest_within_tolerance():
    events = np.array([100, 30, 200])  # unsorted on purpose
    frames = np.array([0, 28, 95, 150, 210, 400])
    np.testing.assert_array_equal(
        align_events(events, frames, tolerance_ns=12), [-1, 1, 0, -1, 2, -1]
    )
    np.testing.assert_array_equal(align_events([], frames, 5), [-1] * 6)
