"""Tracking error measures (pure NumPy): RMSE and the coefficient of determination R^2.

``reference`` is what was asked for (the commanded fingertip path), ``measured`` what
happened. Arrays of shape (N,) or (N, k); NaNs are not skipped silently: filter first.
"""

from __future__ import annotations

import numpy as np

from kerchief.errors import DataError


def _pair(reference, measured) -> tuple[np.ndarray, np.ndarray]:
    ref = np.asarray(reference, dtype=float)
    meas = np.asarray(measured, dtype=float)
    if ref.shape != meas.shape:
        raise DataError(f"reference {ref.shape} and measured {meas.shape} shapes differ")
    if ref.ndim == 0 or ref.shape[0] == 0:
        raise DataError("tracking measures need at least one sample")
    if not (np.all(np.isfinite(ref)) and np.all(np.isfinite(meas))):
        raise DataError("tracking measures got NaN or infinite samples; filter them first")
    return ref, meas


def rmse(reference, measured) -> float:
    """sqrt(mean((reference - measured)^2)) over every element."""
    ref, meas = _pair(reference, measured)
    return float(np.sqrt(np.mean((ref - meas) ** 2)))


def rmse_euclidean(reference, measured) -> float:
    """sqrt(mean over samples of |reference_i - measured_i|^2) for (N, k) point paths."""
    ref, meas = _pair(reference, measured)
    if ref.ndim != 2:
        raise DataError(f"rmse_euclidean needs (N, k) point arrays, got shape {ref.shape}")
    return float(np.sqrt(np.mean(np.sum((ref - meas) ** 2, axis=1))))


def r2(reference, measured) -> float:
    """1 - SS_res / SS_tot, SS_tot about the reference's mean (per column, summed over columns).

    1 is perfect tracking, 0 is no better than the reference's mean, negative is worse.
    A constant reference has no variance to explain: the result is NaN then.
    """
    ref, meas = _pair(reference, measured)
    ss_res = float(np.sum((ref - meas) ** 2))
    ss_tot = float(np.sum((ref - ref.mean(axis=0)) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return 1.0 - ss_res / ss_tot
