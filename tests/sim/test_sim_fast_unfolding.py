"""The compiled fan union area (its shortcut for tiling fans and its breakpoint
construction for the others) against the NumPy reference."""

from __future__ import annotations

import math

import numpy as np

from kerchief.control.strategies import make_strategy
from kerchief.sim import SimParams, rollout
from kerchief.sim.unfolding import (
    _tiled,
    fan_union_area,
    fan_union_area_numpy,
    particle_unfolding,
    plane_fan,
    unfolding_at,
)


def _octagons(rng: np.random.Generator, m: int, wobble: float) -> np.ndarray:
    k = np.arange(8) * 2 * math.pi / 8 + rng.uniform(-wobble, wobble, (m, 8))
    r = rng.uniform(0.5, 1.5, (m, 8))
    return np.stack([r * np.cos(k), r * np.sin(k)], -1)


def test_the_shortcut_equals_the_reference_on_unfolded_flipped_and_folded_fans():
    rng = np.random.default_rng(1)
    upright = _octagons(rng, 400, 0.3)
    fans = np.concatenate([
        upright,
        upright[:, ::-1],  # the same cloth flipped: clockwise
        _octagons(rng, 400, 2.0),  # sectors out of order: folded over
        rng.normal(size=(400, 8, 2)),  # anything, apex possibly outside
    ])  # fmt: skip
    apex = rng.normal(scale=0.3, size=(fans.shape[0], 2))
    union, overlap = fan_union_area(fans, apex)
    ref_union, ref_overlap = fan_union_area_numpy(fans, apex)
    np.testing.assert_allclose(union, ref_union, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(overlap, ref_overlap, rtol=0, atol=1e-12)
    # the shortcut takes the unfolded and flipped fans and refuses the folded ones
    ok = np.array([_tiled(f - a, np.empty(1)) for f, a in zip(fans, apex, strict=True)])
    assert ok[:800].mean() > 0.9
    assert not ok[800:1200][ref_overlap[800:1200] > 1e-9].any()


def test_the_shortcut_equals_the_reference_along_a_simulated_spin():
    p = SimParams(noise=True)
    res = rollout(p, make_strategy("accel"), 6.0, seed=2, record_hz=60.0)
    ring, apex = plane_fan(res.positions_m, p.basis)
    union, overlap = fan_union_area(ring, apex)
    ref_union, ref_overlap = fan_union_area_numpy(ring, apex)
    np.testing.assert_allclose(union, ref_union, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(overlap, ref_overlap, rtol=0, atol=1e-15)


def test_the_unfolding_at_chosen_frames_is_the_reference_of_those_frames():
    """unfolding_at (frames read in place, as the batch records them) against the NumPy
    reference's union of the same frames, folded ones among them."""
    p = SimParams()
    pos = np.random.default_rng(4).normal(scale=0.2, size=(3, 30, 8, 3))  # many fold over
    frames = np.array([0, 7, 8, 29, 13])
    got = unfolding_at(pos, frames, p.basis, p.unfolded_area_m2)
    ring, apex = plane_fan(pos[:, frames], p.basis)
    ref = fan_union_area_numpy(ring, apex)[0] / p.unfolded_area_m2
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(
        got, particle_unfolding(pos[:, frames], p.basis, p.unfolded_area_m2)
    )
    assert got.shape == (3, 5)
