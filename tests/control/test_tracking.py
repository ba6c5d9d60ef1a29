import math

import numpy as np
import pytest

from kerchief.errors import DataError
from kerchief.metrics.tracking import r2, rmse, rmse_euclidean


def test_rmse_analytic():
    ref = np.linspace(0, 1, 11)
    assert rmse(ref, ref + 0.3) == pytest.approx(0.3)
    assert rmse([1.0, -1.0], [0.0, 0.0]) == pytest.approx(1.0)
    pts = np.zeros((4, 2))
    assert rmse_euclidean(pts, pts + [3.0, 4.0]) == pytest.approx(5.0)


def test_r2_analytic():
    ref = np.sin(np.linspace(0, 6, 100))
    assert r2(ref, ref) == 1.0
    assert r2(ref, np.full_like(ref, ref.mean())) == pytest.approx(0.0)
    assert r2(ref, -ref) < 0
    assert math.isnan(r2(np.ones(5), np.ones(5)))
    two = np.stack([ref, 2 * ref], axis=1)
    noisy = two + 0.1
    expected = 1 - np.sum(0.1**2 * np.ones_like(two)) / np.sum((two - two.mean(0)) ** 2)
    assert r2(two, noisy) == pytest.approx(expected)


def test_bad_input_is_refused():
    with pytest.raises(DataError, match="shapes differ"):
        rmse([1, 2], [1, 2, 3])
    with pytest.raises(DataError, match="NaN"):
        r2([1, np.nan], [1, 2])
    with pytest.raises(DataError, match="at least one"):
        rmse([], [])
    with pytest.raises(DataError, match=r"\(N, k\)"):
        rmse_euclidean([1.0, 2.0], [1.0, 2.0])
