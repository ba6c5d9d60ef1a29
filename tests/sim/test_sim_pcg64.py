"""The inline PCG64 normals against NumPy's ``Generator.standard_normal``, bit for bit."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from kerchief.errors import ConfigError
from kerchief.sim.drive import damping_rng
from kerchief.sim.pcg64 import fill_normals, pcg64_state, ziggurat_nor_r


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


def test_only_a_pcg64_state_is_taken():
    with pytest.raises(ConfigError, match="PCG64"):
        pcg64_state(np.random.Generator(np.random.MT19937(0)))
