"""Simulator building blocks against independent truth: geometry, shoelace, analytic physics,
the Floquet code on a damped linear oscillator, fast paths against the NumPy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kerchief.control.strategies import make_strategy
from kerchief.errors import ConfigError, DataError
from kerchief.sim import (
    SampledDrive,
    SimParams,
    newton_fixed_point,
    particle_unfolding,
    rollout,
    rollout_batch,
    signed_polygon_area,
)
from kerchief.sim.drive import DriveArrays
from kerchief.sim.kernel_numba import pack_params
from kerchief.sim.kernel_numpy import collision_dv
from kerchief.sim.rollout import run_kernel


def test_reference_scene_geometry_matches_design():
    p = SimParams()
    assert p.centroid_radius_m == pytest.approx(0.1565, abs=1e-4)
    assert p.springs[2][0] == pytest.approx(0.1198, abs=1e-4)
    assert p.unfolded_area_m2 == pytest.approx(0.0693, abs=1e-4)
    # the unfolded octagon through the centroids has unfolding exactly 1
    flat = np.zeros((8, 3))
    flat[:, :2] = p.material_xy_m
    assert particle_unfolding(flat, p.basis, p.unfolded_area_m2) == pytest.approx(1.0)
    assert p.edges.shape == (16, 2)
    assert SimParams(bending_springs=False).edges.shape == (8, 2)


def test_shoelace_on_known_polygons():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert signed_polygon_area(square) == pytest.approx(4.0)
    assert signed_polygon_area(square[::-1]) == pytest.approx(-4.0)
    tri = np.array([[0, 0], [4, 0], [0, 3]], float)
    assert signed_polygon_area(tri) == pytest.approx(6.0)
    k = np.arange(12) * 2 * math.pi / 12
    dodeca = np.stack([np.cos(k), np.sin(k)], 1)
    assert signed_polygon_area(dodeca) == pytest.approx(0.5 * 12 * math.sin(2 * math.pi / 12))
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)  # two opposite lobes cancel
    assert signed_polygon_area(bowtie) == pytest.approx(0.0)


def _raster_union(ring: np.ndarray, apex: np.ndarray, px_per_unit: float = 800.0) -> float:
    """The fan's union drawn by OpenCV at 1/16 px and counted (an independent area)."""
    import cv2

    lo = np.minimum(ring.min(0), apex) - 0.05
    size = np.ceil((np.maximum(ring.max(0), apex) - lo) * px_per_unit).astype(int) + 4
    img = np.zeros((size[1], size[0]), np.uint8)
    for i in range(len(ring)):
        tri = np.array([apex, ring[i], ring[(i + 1) % len(ring)]])
        cv2.fillPoly(img, [np.round((tri - lo) * px_per_unit * 16).astype(np.int32)], 1, shift=4)
    return img.sum() / px_per_unit**2


def test_unfolding_is_the_union_of_the_fan_not_a_signed_area():
    from kerchief.sim.unfolding import fan_union_area

    rng = np.random.default_rng(5)
    for _ in range(5):  # random, self-crossing fans
        ring, apex = rng.normal(size=(8, 2)), rng.normal(size=2) * 0.3
        union, overlap = fan_union_area(ring, apex)
        assert union == pytest.approx(_raster_union(ring, apex), rel=0.01)
        p, q = ring - apex, np.roll(ring, -1, 0) - apex
        tri = 0.5 * np.abs(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])
        assert overlap == pytest.approx(tri.sum() - union, abs=1e-12)
    # a cloth folded over itself: half the octagon turned back over the other half covers
    # the same half twice, the signed area of the outline cancels to about 0
    k = np.arange(8) * 2 * math.pi / 8
    ring = np.stack([np.cos(k), np.abs(np.sin(k))], 1)
    union, overlap = fan_union_area(ring, np.zeros(2))
    half = 0.5 * abs(float(signed_polygon_area(np.stack([np.cos(k), np.sin(k)], 1))))
    assert union == pytest.approx(half, rel=1e-9) and overlap == pytest.approx(half, rel=0.05)
    assert abs(float(signed_polygon_area(ring))) < 0.5 * half
    # batches broadcast; an unfolded star-shaped fan is its polygon's area
    batch = rng.normal(size=(3, 4, 8, 2))
    got, _ = fan_union_area(batch, np.zeros((3, 4, 2)))
    assert got[2, 1] == pytest.approx(fan_union_area(batch[2, 1], np.zeros(2))[0])
    octagon = np.stack([np.cos(k), np.sin(k)], 1)
    assert fan_union_area(octagon, np.zeros(2))[0] == pytest.approx(2 * math.sqrt(2))


def test_projection_uses_the_rotation_plane():
    p = SimParams(spin_axis=(1.0, 0.0, 0.0), plane_x=(0.0, 1.0, 0.0))
    pts = np.zeros((8, 3))
    pts[:, 1:] = p.material_xy_m  # cloth in the y-z plane, orthogonal to the x spin axis
    assert particle_unfolding(pts, p.basis, p.unfolded_area_m2) == pytest.approx(1.0)
    assert particle_unfolding(pts, SimParams().basis, p.unfolded_area_m2) == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("change", "word"),
    [
        ({"k_tension_n_m": -5.0}, "k_tension_n_m"),
        ({"particle_mass_kg": 0.0}, "particle_mass_kg"),
        ({"restitution": 1.5}, "restitution"),
        ({"gamma_per_s": float("nan")}, "gamma_per_s"),
        ({"damping_mode": "sometimes"}, "damping_mode"),
        ({"k_compression_n_m": 5000.0}, "k_compression_n_m"),
        ({"plane_x": (0.0, 0.0, 1.0)}, "plane_x"),
        ({"no_such_thing": 1.0}, "no_such_thing"),
    ],
)
def test_non_physical_parameters_are_refused_by_name(change, word):
    with pytest.raises(ConfigError, match=word):
        SimParams().with_(**change)


def test_unstable_step_is_refused_with_the_bound():
    with pytest.raises(ConfigError, match=r"substep_s.*stable bound is 0\.000[0-9]+ s"):
        SimParams(k_tension_n_m=10000.0)
    bound = SimParams().stable_substep_bound_s
    assert 1.5e-3 < bound < 3.2e-3  # DESIGN.md: about 1.7-3 ms for k_s = 1000 N/m
    SimParams(substep_s=0.95 * bound)  # just inside is accepted


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_the_bound_predicts_the_linear_blow_up():
    """Just above the bound a tiny perturbation grows; just below it does not (no gravity).

    Symmetric springs (k_c = k_s) make the network linear about the flat rest state, which is
    exactly what the bound is computed for; with soft compression it is conservative."""
    base = SimParams(gravity_m_s2=0.0, k_compression_n_m=1000.0)
    bound = base.stable_substep_bound_s
    growth = []
    for h in (0.9 * bound, 1.1 * bound):
        p = base.with_(substep_s=0.9 * bound)  # validated object, the step is overridden below
        x = np.zeros((8, 3))
        x[:, :2] = p.material_xy_m
        rng = np.random.default_rng(1)
        x += 1e-6 * rng.standard_normal(x.shape)
        n = 400
        arrays = DriveArrays(0.0, h, np.zeros((n + 1, 3)), np.zeros(n + 1), np.ones(n))
        out_x, _ = run_kernel(p, x, np.zeros((8, 3)), arrays, np.array([n]), prm=pack_params(p, h))
        rest = np.zeros((8, 3))
        rest[:, :2] = p.material_xy_m
        growth.append(np.abs(out_x[0] - rest).max())
    assert growth[0] < 1e-5
    assert not growth[1] < 1e-3  # grew by orders of magnitude (or overflowed to nan)


def test_internal_forces_conserve_momentum_and_energy_stays_bounded():
    p = SimParams(gravity_m_s2=0.0, gamma_per_s=0.0, spring_damping_n_s_m=0.0, substep_s=1 / 4800)
    rng = np.random.default_rng(3)
    x = np.zeros((8, 3))
    x[:, :2] = p.material_xy_m
    x += 0.01 * rng.standard_normal(x.shape)
    v = 0.3 * rng.standard_normal((8, 3))
    momentum0 = p.particle_mass_kg * v.sum(0)
    n = 4800
    arrays = DriveArrays(0.0, p.substep_s, np.zeros((n + 1, 3)), np.zeros(n + 1), np.ones(n))
    rec = np.arange(0, n + 1, 20)
    out_x, out_v = run_kernel(p, x, v, arrays, rec, prm=pack_params(p, tethers=False))
    momentum = p.particle_mass_kg * out_v.sum(1)
    assert np.abs(momentum - momentum0).max() < 1e-13
    si, sj, rest = p.springs
    ln = np.linalg.norm(out_x[:, sj] - out_x[:, si], axis=2)
    k = np.where(ln > rest, p.k_tension_n_m, p.k_compression_n_m)
    energy = 0.5 * p.particle_mass_kg * (out_v**2).sum((1, 2)) + (0.5 * k * (ln - rest) ** 2).sum(1)
    assert np.abs(energy / energy[0] - 1).max() < 0.05
    quarter = len(energy) // 4
    assert abs(energy[-quarter:].mean() / energy[:quarter].mean() - 1) < 0.02


def _forced_oscillator_map(omega, zeta, period, n_steps=4000):
    """Exact-enough one-period map of x'' + 2 zeta omega x' + omega^2 x = sin(2 pi t / T) (RK4)."""

    def rhs(t, s):
        return np.stack(
            [
                s[:, 1],
                -(omega**2) * s[:, 0] - 2 * zeta * omega * s[:, 1] + np.sin(2 * np.pi * t / period),
            ],
            axis=1,
        )

    def map_many(states):
        s = np.array(states, float)
        h = period / n_steps
        for i in range(n_steps):
            t = i * h
            k1 = rhs(t, s)
            k2 = rhs(t + h / 2, s + h / 2 * k1)
            k3 = rhs(t + h / 2, s + h / 2 * k2)
            k4 = rhs(t + h, s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return s

    return map_many


def test_floquet_of_a_damped_linear_oscillator():
    omega, zeta, period = 2 * np.pi * 1.3, 0.05, 0.7
    fp = newton_fixed_point(
        _forced_oscillator_map(omega, zeta, period),
        np.array([0.3, -0.2]),
        steps=np.array([1e-6, 1e-6]),
    )
    wd = omega * math.sqrt(1 - zeta**2)
    expected = np.exp((-zeta * omega + np.array([1j, -1j]) * wd) * period)
    got = np.sort_complex(fp.multipliers)
    assert fp.converged and fp.residual < 1e-10
    np.testing.assert_allclose(got, np.sort_complex(expected), atol=1e-8)


def test_collision_impulse_is_exact_and_conserves_momentum():
    """A particle falling onto triangle (contact, 0, 1) leaves with v_n' = -eps v_n."""
    p = SimParams(collisions=True, restitution=0.4, momentum_loss=0.25)
    from kerchief.sim.kernel_numba import collision_pairs

    pp, pa, pb = collision_pairs(p)
    x = np.zeros((8, 3))
    x[:, :2] = p.material_xy_m
    contact = np.zeros(3)
    x[4] = [0.06, 0.03, 0.001]  # above triangle (contact, 0, 1), inside it
    v = np.zeros((8, 3))
    v[4] = [0.5, 0.0, -2.0]
    h = p.substep_s
    dv = collision_dv(
        x, v, contact, contact, np.zeros(3), h, p.particle_mass_kg, 0.4, 0.25, pp, pa, pb
    )
    vn_after = (v + dv)[4, 2] - 0.0  # triangle still at rest? it moves by the impulse:
    tri_v = (v + dv)[[0, 1]]
    tau = 0.001 / (2.0 * h)  # fraction of the step at which it crosses z = 0
    q = np.array([0.06 + tau * h * 0.5, 0.03])
    # barycentric weights of q in (contact, x0, x1)
    mat = np.stack([x[0, :2], x[1, :2]], 1)
    wb, wc = np.linalg.solve(mat, q)
    rel_after = (v + dv)[4] - (wb * tri_v[0] + wc * tri_v[1])
    assert rel_after[2] == pytest.approx(0.4 * 2.0)
    assert rel_after[0] == pytest.approx(0.75 * 0.5)
    # momentum lost only to the kinematic contact, in proportion to its weight 1 - wb - wc
    assert vn_after > 0
    total = p.particle_mass_kg * dv.sum(0)
    j = p.particle_mass_kg * dv[4]
    np.testing.assert_allclose(total, (1 - wb - wc) * j, atol=1e-15)


def test_collisions_change_a_folded_scene_and_fast_path_matches():
    p = SimParams(collisions=True, gravity_m_s2=0.0, initial_state="flat")
    x = np.zeros((8, 3))
    x[:, :2] = p.material_xy_m
    x[4] = [0.06, 0.03, 0.004]
    v = np.zeros((8, 3))
    v[4, 2] = -2.0
    n = 5  # it would cross z = 0 after 2.4 sub-steps
    arrays = DriveArrays(0.0, p.substep_s, np.zeros((n + 1, 3)), np.full(n + 1, 0.0), np.ones(n))
    rec = np.arange(n + 1)
    fast = run_kernel(p, x.copy(), v.copy(), arrays, rec, backend="numba")
    ref = run_kernel(p, x.copy(), v.copy(), arrays, rec, backend="numpy")
    np.testing.assert_allclose(fast[0], ref[0], atol=1e-12)
    off = run_kernel(p.with_(collisions=False), x.copy(), v.copy(), arrays, rec)
    assert off[0][-1, 4, 2] < 0 < fast[0][-1, 4, 2]  # passes through only without collisions


@pytest.mark.parametrize("noise", [False, True])
def test_fast_paths_match_the_numpy_reference(noise):
    p = SimParams(noise=noise, settle_s=0.5)
    drive = make_strategy("accel")
    ref = rollout(p, drive, 1.0, seed=5, record_hz=30, backend="numpy")
    fast = rollout(p, drive, 1.0, seed=5, record_hz=30, backend="numba")
    np.testing.assert_allclose(fast.positions_m, ref.positions_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.velocities_m_s, ref.velocities_m_s, rtol=0, atol=1e-9)
    batch = rollout_batch(p, drive, 1.0, [4, 5], record_hz=30, noise=noise)
    np.testing.assert_allclose(batch.unfolding[1], ref.unfolding, rtol=0, atol=1e-9)


def test_sampled_drive_reproduces_the_strategy():
    s = make_strategy("accel")
    t = np.linspace(0.0, 6.0, 60001)
    drive = SampledDrive.from_arrays((t * 1e9).astype(np.int64), s.contact_xy_m(t), time_unit="ns",
                                     period_s=s.period_s, settle_time_s=s.settle_time_s)  # fmt: skip
    np.testing.assert_allclose(drive.radius_m(t[::100]), s.radius_m(t[::100]), atol=1e-9)
    p = SimParams(settle_s=0.5)
    a = rollout(p, s, 5.0, record_hz=10)
    b = rollout(p, drive, 5.0, record_hz=10)
    assert np.abs(a.unfolding - b.unfolding).max() < 0.01


@pytest.mark.parametrize(
    ("args", "exc"),
    [
        ((np.array([0.0]), np.zeros((1, 2))), DataError),
        ((np.array([0.0, 1.0]), np.zeros((3, 2))), DataError),
        ((np.array([1.0, 0.0]), np.zeros((2, 2))), DataError),
        ((np.array([0.0, np.nan]), np.zeros((2, 2))), DataError),
    ],
)
def test_bad_sampled_drives_are_refused(args, exc):
    with pytest.raises(exc):
        SampledDrive.from_arrays(*args)


def test_bad_rollout_arguments_are_refused():
    s = make_strategy("accel")
    with pytest.raises(ConfigError, match="duration_s"):
        rollout(SimParams(), s, -1.0)
    with pytest.raises(ConfigError, match="backend"):
        rollout(SimParams(), s, 1.0, backend="cuda")
    with pytest.raises(ConfigError, match="radius_m"):
        rollout(SimParams(), object(), 1.0)
