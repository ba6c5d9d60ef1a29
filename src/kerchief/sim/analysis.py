"""Analysis: t90, steady state from Poincaré samples, Newton solve of P(X) = X with the
Floquet multipliers of the converged orbit, and the finite-time one-period Jacobian.

Two different numbers, never to be confused:
- ``floquet_max_abs``: largest |eigenvalue| of dP/dX at a *converged* fixed point of the
  period map (Newton residual reported); meaningful only when the residual is small.
- ``finite_time_jacobian_radius``: spectral radius of dP/dX evaluated at wherever the
  trajectory happens to be after one period; along a trajectory that never settles this is
  not a Floquet multiplier (the paper's 4.29 / 11.77 are most likely of this kind).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kerchief.errors import ConfigError
from kerchief.sim.batch import advance_lanes
from kerchief.sim.drive import sample_drive
from kerchief.sim.kernel_numba import collision_pairs, integrate_many, pack_params
from kerchief.sim.kernel_numpy import integrate_one_numpy
from kerchief.sim.params import N_PARTICLES, SimParams

MapMany = Callable[[np.ndarray], np.ndarray]  # (B, n) states -> (B, n) states one period on


def default_fd_steps(n_state: int) -> np.ndarray:
    """Central-difference steps: 1e-7 m for positions, 1e-6 m/s for velocities."""
    half = n_state // 2
    return np.concatenate([np.full(half, 1e-7), np.full(n_state - half, 1e-6)])


def jacobian_central(map_many: MapMany, x: np.ndarray, steps: np.ndarray):
    """P(x) and the central-difference Jacobian dP/dx, from one batched call of 2n + 1 maps."""
    n = x.size
    batch = np.repeat(x[None, :], 2 * n + 1, axis=0)
    idx = np.arange(n)
    batch[1 + idx, idx] += steps
    batch[1 + n + idx, idx] -= steps
    out = map_many(batch)
    jac = (out[1 : n + 1] - out[n + 1 :]).T / (2.0 * steps[None, :])
    return out[0], jac


@dataclass(frozen=True)
class FixedPointResult:
    """Newton solve of P(X) = X; multipliers are eigenvalues of dP/dX at the final state."""

    state: np.ndarray
    residual: float  # |P(X) - X|_2 at the returned state
    converged: bool
    iterations: int
    multipliers: np.ndarray

    @property
    def max_abs_multiplier(self) -> float:
        return float(np.max(np.abs(self.multipliers)))


def newton_fixed_point(
    map_many: MapMany,
    x0: np.ndarray,
    *,
    steps: np.ndarray | None = None,
    tol: float = 1e-10,
    max_iter: int = 12,
) -> FixedPointResult:
    """Newton iteration X <- X - (J - I)^-1 (P(X) - X) with a central-difference J."""
    x = np.asarray(x0, dtype=float).copy()
    steps = default_fd_steps(x.size) if steps is None else np.asarray(steps, dtype=float)
    eye = np.eye(x.size)
    px, jac = jacobian_central(map_many, x, steps)
    it = 0
    while it < max_iter:
        res = px - x
        if not np.all(np.isfinite(res)) or np.linalg.norm(res) < tol:
            break
        try:
            dx = np.linalg.solve(jac - eye, -res)
        except np.linalg.LinAlgError:
            break
        x = x + dx
        it += 1
        px, jac = jacobian_central(map_many, x, steps)
    residual = float(np.linalg.norm(px - x))
    ok = bool(np.isfinite(residual) and residual < tol)
    mult = np.linalg.eigvals(jac) if np.all(np.isfinite(jac)) else np.full(x.size, np.nan)
    return FixedPointResult(x, residual, ok, it, mult)


def spectral_radius(jac: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(jac)))) if np.all(np.isfinite(jac)) else math.nan


# ---- the simulator's period map ---------------------------------------------------------------
def period_map(
    params: SimParams, drive: object, t0_s: float, period_s: float, *, backend: str = "numba"
) -> MapMany:
    """P: X(t0) -> X(t0 + T) of the noise-free sim, batched over states (x then v, flat).

    The sub-step is nudged to T / round(T / h) so one period is a whole number of sub-steps.
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise ConfigError(f"period_s={period_s!r} must be > 0")
    n = max(1, int(round(period_s / params.substep_s)))
    h = period_s / n
    arrays = sample_drive(params, drive, t0_s, n, noise=False, substep_s=h)
    prm = pack_params(params, h)
    si, sj, rest = params.springs
    pp, pa, pb = collision_pairs(params)
    mat = params.material_xy_m
    rec = np.array([n], np.int64)
    d, e, xi = arrays.contact_m[None], arrays.rest_radius_m[None], arrays.xi_rand[None]

    def map_many(states: np.ndarray) -> np.ndarray:
        b = states.shape[0]
        half = N_PARTICLES * 3
        x = np.ascontiguousarray(states[:, :half].reshape(b, N_PARTICLES, 3))
        v = np.ascontiguousarray(states[:, half:].reshape(b, N_PARTICLES, 3))
        out_x = np.zeros((b, 1, N_PARTICLES, 3))
        out_v = np.zeros_like(out_x)
        if backend == "numba" and not params.collisions:
            return advance_lanes(params, arrays, x, v)
        if backend == "numba":
            integrate_many(x, v, d, e, xi, np.zeros(b, np.int64), prm, si, sj, rest, mat,
                           pp, pa, pb, rec, out_x, out_v)  # fmt: skip
        else:
            for j in range(b):
                integrate_one_numpy(x[j], v[j], d[0], e[0], xi[0], prm, si, sj, rest, mat,
                                    pp, pa, pb, rec, out_x[j], out_v[j])  # fmt: skip
        return np.concatenate([out_x.reshape(b, -1), out_v.reshape(b, -1)], axis=1)

    return map_many


def floquet_analysis(
    params: SimParams, drive: object, state: np.ndarray, t0_s: float, period_s: float, **kw
) -> FixedPointResult:
    """Newton solve of the sim's P(X) = X from ``state`` at ``t0_s``; Floquet multipliers."""
    return newton_fixed_point(period_map(params, drive, t0_s, period_s), state, **kw)


def finite_time_jacobian_radius(
    params: SimParams, drive: object, state: np.ndarray, t0_s: float, period_s: float
) -> float:
    """Spectral radius of the one-period Jacobian at ``state`` (no fixed point sought)."""
    _, jac = jacobian_central(
        period_map(params, drive, t0_s, period_s),
        np.asarray(state, float),
        default_fd_steps(state.size),
    )
    return spectral_radius(jac)
