"""The structure-of-arrays batch against the NumPy reference: per-lane parameters, drives,
seeds, settling and noise inside the batch, and the period map built on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kerchief.control.strategies import make_strategy
from kerchief.errors import ConfigError
from kerchief.sim import SampledDrive, SimParams, rollout
from kerchief.sim.analysis import period_map
from kerchief.sim.batch import rollout_lanes
from kerchief.sim.rollout import flat_starts, record_indices


@pytest.mark.parametrize("noise", [False, True])
def test_lanes_with_their_own_parameters_match_the_reference(noise):
    base = SimParams(noise=noise, settle_s=0.5)
    lanes = [
        base,
        base.with_(gamma_per_s=2.0, k_tension_n_m=500.0),
        base.with_(spring_damping_n_s_m=0.4, tip_radius_m=0.25, k_compression_n_m=20.0),
    ]
    t = np.linspace(0.0, 0.6, 61)
    recorded = SampledDrive.from_arrays(
        t, np.stack([0.03 * np.cos(12 * t), 0.03 * np.sin(12 * t)], axis=1)
    )
    drives = [make_strategy("accel"), recorded, make_strategy("accel")]
    seeds = [3, 11, 4]
    n = 600  # 0.5 s: the recorded drive ends at 0.6 s, the others go on
    rec = record_indices(base, n, 60.0)
    out_x, out_v = rollout_lanes(lanes, drives, seeds, n, rec)
    for b, (p, d, s) in enumerate(zip(lanes, drives, seeds, strict=True)):
        ref = rollout(p, d, n * p.substep_s, seed=s, record_hz=60.0, backend="numpy")
        np.testing.assert_allclose(out_x[b], ref.positions_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out_v[b], ref.velocities_m_s, rtol=0, atol=1e-9)
    # the lanes really differ (a parameter that reached no lane would pass the above too)
    assert np.abs(out_x[0] - out_x[2]).max() > 1e-3


def test_lanes_must_share_structural_fields():
    drive = make_strategy("accel")
    with pytest.raises(ConfigError, match="rest_follow"):
        rollout_lanes(
            [SimParams(), SimParams(rest_follow="initial")], [drive] * 2, [0, 1], 10, np.arange(3)
        )


def test_period_map_batch_matches_the_reference_map():
    p = SimParams()
    drive = make_strategy("accel")
    res = rollout(p, drive, 6.0, record_hz=10.0)
    x0 = res.poincare_states[-1]
    rng = np.random.default_rng(0)
    states = x0[None] + 1e-4 * rng.standard_normal((5, x0.size))
    fast = period_map(p, drive, float(res.poincare_t_s[-1]), drive.period_s)(states)
    ref = period_map(p, drive, float(res.poincare_t_s[-1]), drive.period_s, backend="numpy")(states)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)


def test_a_second_topology_gets_its_own_generated_kernel():
    # without bending springs the generated lane loop has 8 springs, not 16
    p = SimParams(bending_springs=False, settle_s=0.2, noise=True)
    drive = make_strategy("accel")
    n = 400
    rec = record_indices(p, n, 60.0)
    out_x, _ = rollout_lanes([p, p], [drive, drive], [5, 6], n, rec)
    for b, s in enumerate([5, 6]):
        ref = rollout(p, drive, n * p.substep_s, seed=s, record_hz=60.0, backend="numpy")
        np.testing.assert_allclose(out_x[b], ref.positions_m, rtol=0, atol=1e-9)
    with_bending = rollout_lanes([p.with_(bending_springs=True)], [drive], [5], n, rec)[0]
    assert np.abs(with_bending[0] - out_x[0]).max() > 1e-4


def test_a_settled_lane_is_settled_once_and_reused_bit_for_bit():
    from kerchief.sim import settle

    p = SimParams(noise=True, settle_s=0.3)
    drive = make_strategy("accel")
    n, rec = 300, np.arange(0, 301, 50)
    settle.clear_settled()
    alone = rollout_lanes([p], [drive], [4], n, rec)[0]
    # gamma and the noise levels are not read while hanging still: one settling for both
    settle.clear_settled()
    lanes = [p.with_(gamma_per_s=3.0), p, p.with_(k_compression_n_m=30.0)]
    both = rollout_lanes(lanes, [drive] * 3, [4, 4, 4], n, rec)[0]
    assert len(settle._SETTLED) == 2  # k_c hangs differently
    np.testing.assert_array_equal(both[1], alone[0])
    again = rollout_lanes(lanes, [drive] * 3, [4, 4, 4], n, rec)[0]  # all from the cache
    np.testing.assert_array_equal(again, both)
    assert np.abs(both[0] - both[1]).max() > 1e-6  # gamma still acts after the settling


def test_the_shared_tether_table_gives_the_per_lane_square_roots_bit_for_bit():
    from kerchief.sim import settle

    p = SimParams(noise=True, settle_s=0.2)
    drive = make_strategy("accel")
    n, rec = 400, np.arange(0, 401, 40)
    shared = rollout_lanes([p, p], [drive] * 2, [1, 2], n, rec)[0]  # one table for all lanes
    # another tip radius in the batch: every lane takes its own square roots (settling too)
    settle.clear_settled()
    own = rollout_lanes([p, p.with_(tip_radius_m=0.25), p], [drive] * 3, [1, 1, 2], n, rec)[0]
    np.testing.assert_array_equal(own[[0, 2]], shared)


@pytest.mark.parametrize("rest_follow", ["radius", "initial", "center"])
def test_flat_starts_are_the_seeded_generators_jitter_bit_for_bit(rest_follow):
    """Each lane's flat start as written with one Generator per seed (the former code)."""
    rng = np.random.default_rng(0)
    p = SimParams(rest_follow=rest_follow, initial_jitter_m=0.004)
    seeds = np.array([0, 5, 2**33 + 1, 77, 10**9])
    plane0 = rng.normal(0.0, 0.05, (seeds.size, 3))
    mat = p.material_xy_m * rng.uniform(0.8, 1.2, (seeds.size, 1, 1))
    jitter = rng.uniform(0.0, 0.01, seeds.size)
    got = flat_starts(p, mat, jitter, plane0, seeds)
    for b, s in enumerate(seeds.tolist()):
        p0 = plane0[b]
        e0 = 0.0 if rest_follow == "center" else math.hypot(p0[0], p0[1])
        plane = np.zeros((8, 3))
        plane[:, :2] = mat[b] + np.array([p0[0] - e0, p0[1]])
        plane[:, 2] = p0[2]
        plane += jitter[b] * np.random.default_rng(s).standard_normal((8, 3))
        np.testing.assert_array_equal(got[b], plane @ p.basis)


def test_velocities_only_at_the_records_asked_for_are_the_full_records_rows():
    p = SimParams(noise=True, settle_s=0.1)
    drive = make_strategy("accel")
    rec = np.array([0, 40, 64, 65, 200])
    lanes = ([p] * 3, [drive] * 3, [1, 2, 3], 200, rec)
    x, v = rollout_lanes(*lanes)
    for precision in ("float64", "float32"):
        full = rollout_lanes(*lanes, precision=precision)
        xs, vs = rollout_lanes(*lanes, precision=precision, v_at=[3, 1])
        np.testing.assert_array_equal(xs, full[0])
        np.testing.assert_array_equal(vs, full[1][:, [3, 1]])
    assert np.abs(v[:, 3] - v[:, 1]).max() > 1e-3  # the records differ
    for bad in ([5], [-1], [1, 1]):
        with pytest.raises(ConfigError, match="v_at"):
            rollout_lanes(*lanes, v_at=bad)
