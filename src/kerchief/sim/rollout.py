"""Rollouts: initial state, settling, integration through a backend, recorded results."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from kerchief.errors import ConfigError
from kerchief.sim.drive import DriveArrays, plane_positions, sample_drive
from kerchief.sim.kernel_numba import collision_pairs, integrate_one, pack_params
from kerchief.sim.kernel_numpy import integrate_one_numpy
from kerchief.sim.params import N_PARTICLES, SimParams
from kerchief.sim.pcg64 import normals_rows, seed_states
from kerchief.sim.unfolding import particle_unfolding

BACKENDS = ("numba", "numpy")
SETTLE_MIN_DAMPING = 0.5  # N s/m, axial damping while hanging still
SETTLE_GAMMA_PER_S = 8.0


def _check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ConfigError(f"unknown sim backend {backend!r}; choose one of {', '.join(BACKENDS)}")


def run_kernel(
    params: SimParams,
    x: np.ndarray,
    v: np.ndarray,
    arrays: DriveArrays,
    rec_idx: np.ndarray,
    *,
    backend: str = "numba",
    prm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate (x, v) in place through ``arrays``; returns states at ``rec_idx`` sub-steps."""
    _check_backend(backend)
    si, sj, rest = params.springs
    pp, pa, pb = collision_pairs(params)
    prm = pack_params(params, arrays.substep_s) if prm is None else prm
    rec_idx = np.ascontiguousarray(rec_idx, dtype=np.int64)
    out_x = np.zeros((rec_idx.size, N_PARTICLES, 3))
    out_v = np.zeros_like(out_x)
    fn = integrate_one if backend == "numba" else integrate_one_numpy
    fn(x, v, arrays.contact_m, arrays.rest_radius_m, arrays.xi_rand, prm, si, sj, rest,
       params.material_xy_m, pp, pa, pb, rec_idx, out_x, out_v)  # fmt: skip
    return out_x, out_v


def flat_state(
    params: SimParams, drive: object, seed: int, plane0_m: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The flat start: material layout shifted so the contact sits at material point e
    (``plane0_m``: the drive's plane position at t = 0 when the caller has it)."""
    p0 = plane_positions(drive, np.array([0.0]))[0] if plane0_m is None else plane0_m
    x = flat_starts(params, params.material_xy_m[None], np.array([params.initial_jitter_m]),
                    np.asarray(p0, float)[None], np.array([seed]))  # fmt: skip
    return x[0], np.zeros((N_PARTICLES, 3))


def flat_starts(
    params: SimParams, mat: np.ndarray, jitter_m: np.ndarray, plane0_m: np.ndarray, seeds
) -> np.ndarray:
    """Flat start positions (B, 8, 3) of B lanes sharing ``params``' rest rule and basis:
    lane b's material ``mat[b]`` (8, 2) shifted so the contact at ``plane0_m[b]`` sits at
    material point e, jittered by ``jitter_m[b]`` times the 24 normals that
    ``default_rng(seeds[b]).standard_normal((8, 3))`` draws (drawn inline, no generators)."""
    p0 = plane0_m
    hyp = [math.hypot(a, b) for a, b in p0[:, :2].tolist()]  # Python's hypot, as ever
    e0 = np.array(hyp) if params.rest_follow in ("radius", "initial") else np.zeros(len(p0))
    plane = np.empty((len(p0), N_PARTICLES, 3))
    plane[:, :, :2] = mat + np.stack([p0[:, 0] - e0, p0[:, 1]], axis=1)[:, None]
    plane[:, :, 2] = p0[:, 2:3]
    normals = normals_rows(seed_states(seeds), 3 * N_PARTICLES)
    plane += jitter_m[:, None, None] * normals.reshape(plane.shape)
    return plane @ params.basis


@lru_cache(maxsize=256)
def _settled(params: SimParams, p0: tuple, e0: float, seed: int, backend: str):
    held = _HeldDrive(np.array(p0))
    x, v = flat_state(params, held, seed)
    n = int(round(params.settle_s / params.substep_s))
    if n == 0:
        return x, v
    settle_params = params.with_(
        spring_damping_n_s_m=max(params.spring_damping_n_s_m, SETTLE_MIN_DAMPING)
    )
    arrays = DriveArrays(
        t0_s=0.0,
        substep_s=params.substep_s,
        contact_m=np.tile(np.array(p0) @ params.basis, (n + 1, 1)),
        rest_radius_m=np.full(n + 1, e0),
        xi_rand=np.ones(n),
    )
    prm = pack_params(settle_params)
    prm[7] = math.exp(-SETTLE_GAMMA_PER_S * params.substep_s)  # P_XI
    run_kernel(settle_params, x, v, arrays, np.array([n]), backend=backend, prm=prm)
    x.flags.writeable = False
    v.flags.writeable = False
    return x, v


@dataclass(frozen=True)
class _HeldDrive:
    plane_m: np.ndarray

    def contact_plane_m(self, t_s):
        return np.tile(self.plane_m, (np.size(t_s), 1))


def initial_state(params: SimParams, drive: object, seed: int = 0, backend: str = "numba"):
    """(x, v) at t = 0: flat, or the hanging drape after ``settle_s`` with the contact held."""
    if params.initial_state == "flat":
        return flat_state(params, drive, seed)
    p0 = plane_positions(drive, np.array([0.0]))[0]
    e0 = float(sample_drive(params, drive, 0.0, 1, noise=False).rest_radius_m[0])
    x, v = _settled(params, tuple(float(c) for c in p0), e0, int(seed), backend)
    return x.copy(), v.copy()


def poincare_indices(drive: object, params: SimParams, n: int) -> tuple[np.ndarray, float | None]:
    """Sub-step indices t0 + j T (t0 = the drive's settle time) within [0, n]."""
    period = getattr(drive, "period_s", None)
    if period is None or not period > 0:
        return np.zeros(0, np.int64), None
    h = params.substep_s
    kstep = max(1, int(round(period / h)))
    k0 = int(math.ceil(float(getattr(drive, "settle_time_s", 0.0) or 0.0) / h - 1e-9))
    return np.arange(k0, n + 1, kstep, dtype=np.int64), kstep * h


@dataclass
class RolloutResult:
    """A recorded rollout. Positions are world-frame metres; t_s starts at 0 after settling."""

    t_s: np.ndarray
    positions_m: np.ndarray  # (n_rec, 8, 3)
    velocities_m_s: np.ndarray  # (n_rec, 8, 3)
    contact_m: np.ndarray  # (n_rec, 3)
    unfolding: np.ndarray  # (n_rec,)
    poincare_t_s: np.ndarray  # (n_p,)
    poincare_states: np.ndarray  # (n_p, 48): x then v, flattened
    period_s: float | None
    edges: np.ndarray  # spring (i, j) pairs; tethers join the contact to every particle
    final_x: np.ndarray
    final_v: np.ndarray
    params: SimParams = field(repr=False)

    @property
    def final_unfolding(self) -> float:
        """Mean unfolding over the last drive period (last second if the drive has none)."""
        window = self.period_s or 1.0
        sel = self.t_s >= self.t_s[-1] - window + 1e-12
        return float(np.mean(self.unfolding[sel]))

    def summary(self) -> dict:
        from kerchief.metrics.series import time_to_stay_above

        t_ns = np.rint(np.asarray(self.t_s) * 1e9).astype(np.int64)
        t90_s = time_to_stay_above(t_ns, self.unfolding, 0.9, t0_ns=0)
        return {
            "final_unfolding": self.final_unfolding,
            "t90_s": t90_s if math.isfinite(t90_s) else None,
            "t_steady_s": steady_time_s(self.poincare_t_s, self.poincare_states),
        }


def record_indices(params: SimParams, n: int, record_hz: float) -> np.ndarray:
    if not (math.isfinite(record_hz) and record_hz > 0):
        raise ConfigError(f"record_hz={record_hz!r} must be > 0")
    stride = max(1, int(round(1.0 / (record_hz * params.substep_s))))
    return np.arange(0, n + 1, stride, dtype=np.int64)


def n_substeps_for(params: SimParams, duration_s: float) -> int:
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration_s={duration_s!r} must be > 0")
    return max(1, int(round(duration_s / params.substep_s)))


def rollout(
    params: SimParams,
    drive: object,
    duration_s: float,
    *,
    seed: int = 0,
    record_hz: float = 120.0,
    backend: str = "numba",
    noise: bool | None = None,
) -> RolloutResult:
    """Simulate ``duration_s`` of ``drive`` from the initial state; record at ``record_hz``."""
    _check_backend(backend)
    n = n_substeps_for(params, duration_s)
    arrays = sample_drive(params, drive, 0.0, n, seed=seed, noise=noise)
    x, v = initial_state(params, drive, seed, backend)
    rec = record_indices(params, n, record_hz)
    pidx, period = poincare_indices(drive, params, n)
    all_idx = np.union1d(rec, pidx)
    out_x, out_v = run_kernel(params, x, v, arrays, all_idx, backend=backend)
    where_rec = np.searchsorted(all_idx, rec)
    where_p = np.searchsorted(all_idx, pidx)
    h = params.substep_s
    pos = out_x[where_rec]
    return RolloutResult(
        t_s=rec * h,
        positions_m=pos,
        velocities_m_s=out_v[where_rec],
        contact_m=arrays.contact_m[rec],
        unfolding=particle_unfolding(
            pos, params.basis, params.unfolded_area_m2, arrays.contact_m[rec]
        ),
        poincare_t_s=pidx * h,
        poincare_states=np.concatenate(
            [
                out_x[where_p].reshape(len(pidx), 3 * N_PARTICLES),
                out_v[where_p].reshape(len(pidx), 3 * N_PARTICLES),
            ],
            axis=1,
        ),
        period_s=period,
        edges=params.edges,
        final_x=x,
        final_v=v,
        params=params,
    )


def steady_time_s(
    poincare_t_s: np.ndarray, states: np.ndarray, rel_tol: float = 0.01
) -> float | None:
    """First Poincaré sample after which the relative state change per period stays < tol."""
    if len(poincare_t_s) < 3:
        return None
    change = np.linalg.norm(np.diff(states, axis=0), axis=1)
    scale = np.maximum(np.linalg.norm(states[:-1], axis=1), 1e-300)
    bad = np.nonzero(change / scale >= rel_tol)[0]
    if bad.size == 0:
        return float(poincare_t_s[0])
    last = bad[-1]
    return None if last == len(change) - 1 else float(poincare_t_s[last + 1])
