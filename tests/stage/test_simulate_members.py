"""The incremental simulator steps its ensemble in one compiled call: the same numbers, bit
for bit, as the per-member kernel (``run_kernel``) it replaced, frame after frame."""

from __future__ import annotations

import numpy as np

from kerchief.metrics.series import median_of_few
from kerchief.sim import SampledDrive, SimParams
from kerchief.sim.drive import sample_drive
from kerchief.sim.kernel_numba import collision_pairs, integrate_members, pack_params
from kerchief.sim.rollout import initial_state, run_kernel


def test_one_call_for_the_ensemble_equals_each_member_on_its_own():
    params = SimParams()
    t = np.linspace(0.0, 2.0, 61)
    tip = np.column_stack([0.05 + 0.01 * np.cos(6 * t), 0.01 * np.sin(6 * t), np.zeros_like(t)])
    drive = SampledDrive.from_arrays(t, tip)
    states = [initial_state(params, drive, seed) for seed in range(8)]
    xs = np.array([x for x, _ in states])
    vs = np.array([v for _, v in states])
    alone = [(x.copy(), v.copy()) for x, v in states]
    pairs = collision_pairs(params)
    si, sj, rest = params.springs
    t_s, rng = 0.0, np.random.default_rng(0)
    for _ in range(30):  # frames a jittered 33 ms apart: a new sub-step length each time
        dt_s = 1 / 30 + rng.normal(0, 2e-3)
        n_sub = max(1, round(dt_s / params.substep_s))
        h = dt_s / n_sub
        arrays = sample_drive(params, drive, t_s, n_sub, noise=False, substep_s=h)
        prm, rec = pack_params(params, h), np.array([n_sub])
        want = [run_kernel(params, x, v, arrays, rec, prm=prm, pairs=pairs) for x, v in alone]
        out_x = np.empty((8, 1, 8, 3))
        out_v = np.empty_like(out_x)
        integrate_members(xs, vs, arrays.contact_m, arrays.rest_radius_m, arrays.xi_rand, prm,
                          si, sj, rest, params.material_xy_m, *pairs, rec, out_x, out_v)  # fmt: skip
        for b, (x, v) in enumerate(alone):
            assert np.array_equal(xs[b], x) and np.array_equal(vs[b], v)
            assert np.array_equal(out_x[b], want[b][0]) and np.array_equal(out_v[b], want[b][1])
        t_s += dt_s
    assert not np.array_equal(xs[0], xs[1])  # the members do differ (seeded starts)


def test_the_ensemble_median_is_numpys():
    """The cached median the simulator predicts: float(np.median) exactly, NaN and inf
    included, for odd and even ensembles."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 7, 8):
        for _ in range(2000):
            u = rng.random(n) * rng.choice([1e-3, 1.0, 1e3])
            if rng.random() < 0.1:
                u[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
            want, got = float(np.median(u)), median_of_few(u)
            assert want == got or (np.isnan(want) and np.isnan(got)), (u, want, got)
