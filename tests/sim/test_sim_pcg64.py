"""The inline PCG64 normals against NumPy's ``Generator.standard_normal``, bit for bit."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from kerchief.errors import ConfigError
from kerchief.sim.drive import damping_rng
from kerchief.sim.pcg64 import (
    fill_normals,
    fill_normals_lanes,
    normals_rows,
    pcg64_state,
    seed_states,
    ziggurat_nor_r,
)


@nb.njit
def _draw(st, n):
    out = np.empty((st.shape[0], n))
    for w in range(st.shape[0]):
        fill_normals(st, w, out[w, :1])  # in pieces: the state carries over
        fill_normals(st, w, out[w, 1:])
    return out


def test_the_inline_normals_are_numpys_stream_and_leave_its_state():
    gens = [np.random.default_rng(s) for s in (0, 7, 7919, 2**40 + 3)] + [damping_rng(5)]
    st = np.stack([pcg64_state(g) for g in gens])
    n = 60_000
    got = _draw(st, n)
    for w, g in enumerate(gens):
        np.testing.assert_array_equal(got[w], g.standard_normal(n))
        # the same words consumed: the wedge and tail rejections drew what NumPy drew
        np.testing.assert_array_equal(st[w], pcg64_state(g))
    # the tail branch (|x| beyond the ziggurat's base strip) really ran
    assert (np.abs(got) > ziggurat_nor_r).sum() > 10


@pytest.mark.parametrize("n_lanes", [5, 4])
def test_the_interleaved_lanes_draw_each_lanes_own_stream(n_lanes):
    """fill_normals_lanes (two lanes a step, an odd last lane alone) gives column w what
    Generator.standard_normal gives lane w's generator, in pieces, its state left as NumPy's."""
    gens = [np.random.default_rng(s) for s in (0, 7, 7919, 2**40 + 3)] + [damping_rng(5)]
    gens = gens[:n_lanes]
    st = np.stack([pcg64_state(g) for g in gens])
    n = 40_000
    got = np.empty((n, n_lanes))
    fill_normals_lanes(st, got[:3])
    fill_normals_lanes(st, got[3:])
    for w, g in enumerate(gens):
        np.testing.assert_array_equal(got[:, w], g.standard_normal(n))
        np.testing.assert_array_equal(st[w], pcg64_state(g))
    assert (np.abs(got) > ziggurat_nor_r).sum() > 5  # the tail branch ran


def test_only_a_pcg64_state_is_taken():
    with pytest.raises(ConfigError, match="PCG64"):
        pcg64_state(np.random.Generator(np.random.MT19937(0)))


# one-word, two-word (2^32 and beyond) and boundary seeds, then a run of small ones
SEEDS = np.array([0, 1, 7, 2**31, 2**32 - 1, 2**32, 2**32 + 5, 2**40 + 3, 2**62, 10**6]
                 + list(range(2, 600)), np.int64)  # fmt: skip


@pytest.mark.parametrize(("offset", "tag"), [(0, None), (7919, None), (0, 1), (3, 2)])
def test_inline_seeding_is_numpys_seed_sequence_and_pcg64_seeding(offset, tag):
    got = seed_states(SEEDS, offset, tag)
    for s, row in zip(SEEDS.tolist(), got, strict=True):
        entropy = s + offset if tag is None else [s + offset, tag]
        np.testing.assert_array_equal(row, pcg64_state(np.random.default_rng(entropy)))


def test_normals_from_seeded_rows_are_each_seeds_stream():
    got = normals_rows(seed_states(SEEDS[:40]), 24)
    for s, row in zip(SEEDS[:40].tolist(), got, strict=True):
        np.testing.assert_array_equal(row, np.random.default_rng(s).standard_normal(24))


def test_negative_seeds_are_refused():
    with pytest.raises(ConfigError, match="non-negative"):
        seed_states(np.array([3, -1]))
    with pytest.raises(ValueError):  # NumPy refuses them as well
        np.random.default_rng(-1)
