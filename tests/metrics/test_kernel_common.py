"""The shared compiled helpers: the two middle values against NumPy's sort."""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.metrics.kernel_common import middle


def _want(x: np.ndarray) -> tuple[float, float]:
    s = np.sort(x)
    return float(s[(x.size - 1) // 2]), float(s[x.size // 2])


@pytest.mark.parametrize("n", [1, 2, 3, 10, 4095, 4096, 4097, 31_581, 31_582, 100_000])
def test_middle_is_the_sorted_middle(n):
    """Exact order statistics on both paths (the quickselect below 4 096 values, the
    sampled bracket above): random, few distinct values (ties at the bracket's ends),
    constant, sorted and reversed data."""
    rng = np.random.default_rng(n)
    cases = (rng.random(n), rng.integers(0, 5, n).astype(float), np.ones(n),
             np.arange(n, dtype=float), np.arange(n, 0, -1, dtype=float))  # fmt: skip
    for x in cases:
        got = middle(x.copy(), n, np.empty(n))
        assert got == _want(x)


def test_middle_when_the_sample_misses_the_middle():
    """Data whose strided sample is unrepresentative (every sampled slot small, the rest
    large): the bracket misses the middle ranks and the full quickselect answers."""
    n = 20_000
    x = np.full(n, 1e6) + np.arange(n)
    x[:: n // 1024] = -np.arange(x[:: n // 1024].size, dtype=float)
    assert middle(x.copy(), n, np.empty(n)) == _want(x)


def test_counted_middle_is_the_sorted_middle():
    """The middle of counted integers (the area's and the tracker's depth medians) against
    NumPy's sort, and the counts left zero for the next call."""
    from kerchief.metrics.kernel_common import counted_middle

    rng = np.random.default_rng(3)
    counts = np.zeros(65536, np.int64)
    for n in (1, 2, 3, 10, 1001, 40_000):
        for x in (rng.integers(1, 65536, n), rng.integers(700, 705, n), np.full(n, 9)):
            np.add.at(counts, x, 1)
            got = counted_middle(counts, n, int(x.min()), int(x.max()))
            assert got == (n, *_want(x.astype(float)))
            assert not counts.any()
    assert counted_middle(counts, 0, 65536, 0) == (0, 0.0, 0.0)
