"""The generated sub-step's order (kernel_fused._schedule): each particle's force sums its
springs in the spring list's order, then its tether, and the particle is updated only after
every spring that reads it; this is what keeps the reordered kernel bit-identical."""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.sim import SimParams
from kerchief.sim.kernel_fused import _schedule


def _topologies():
    si, sj, _ = SimParams().springs
    yield si, sj, 8
    yield si[::-1].copy(), sj[::-1].copy(), 8  # another order of the same springs
    yield np.array([0, 1, 2]), np.array([1, 2, 0]), 4  # particle 3 has no spring


@pytest.mark.parametrize("si, sj, n", list(_topologies()))
def test_each_force_keeps_the_list_order_and_particles_finish_after_their_springs(si, sj, n):
    order = _schedule(si, sj, n)
    springs = [k for kind, k in order if kind == "spring"]
    assert sorted(springs) == list(range(si.size))  # every spring once
    assert sorted(k for kind, k in order if kind == "particle") == list(range(n))
    pos = {e: i for i, e in enumerate(order)}
    for i in range(n):
        on = [s for s in range(si.size) if i in (si[s], sj[s])]
        # the springs on particle i in the schedule come in list order ...
        assert sorted(on, key=lambda s: pos[("spring", s)]) == on
        # ... and all before the particle's tether and update
        assert all(pos[("spring", s)] < pos[("particle", i)] for s in on)


def test_the_cloth_particles_finish_early():
    si, sj, _ = SimParams().springs
    order = _schedule(si, sj, 8)
    first = next(i for i, (kind, _) in enumerate(order) if kind == "particle")
    assert first < len(order) // 2  # a particle leaves the registers before half the springs
