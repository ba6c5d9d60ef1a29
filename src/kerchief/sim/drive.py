"""Drives: whatever moves the contact point, sampled into arrays before integration.

A drive is duck-typed: either an object with ``radius_m(t)`` and ``phase_rad(t)`` (the
strategies in :mod:`kerchief.control.strategies` qualify; the sim never imports them), or
an object with ``contact_plane_m(t)`` returning rotation-plane coordinates (u, v, w) of the
contact, such as :class:`SampledDrive` built from a recorded fingertip path. The fast
kernels only ever see the arrays :func:`sample_drive` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kerchief.errors import ConfigError, DataError
from kerchief.sim.kernel_numba import ou_recursion
from kerchief.sim.params import SimParams


@dataclass(frozen=True)
class SampledDrive:
    """A contact trajectory given as samples, linearly interpolated (held beyond its ends).

    ``plane_m`` are rotation-plane coordinates (u along plane x, v along plane y, w along the
    spin axis). The rest-length radius e(t) is the radial distance sqrt(u^2 + v^2).
    """

    t_s: np.ndarray
    plane_m: np.ndarray  # (n, 3)
    period_s: float | None = None
    settle_time_s: float = 0.0

    @classmethod
    def from_arrays(
        cls,
        t: np.ndarray,
        xy_m: np.ndarray,
        *,
        time_unit: str = "s",
        period_s: float | None = None,
        settle_time_s: float = 0.0,
    ) -> SampledDrive:
        """Build from times (``time_unit`` "s" or "ns") and (n, 2) or (n, 3) positions in metres.

        Times in ns are shifted so the first sample is t = 0 s.
        """
        if time_unit not in ("s", "ns"):
            raise ConfigError(f"time_unit must be 's' or 'ns', got {time_unit!r}")
        t_arr = np.asarray(t)
        pos = np.asarray(xy_m, dtype=float)
        if t_arr.ndim != 1 or t_arr.size < 2:
            raise DataError("a sampled drive needs at least 2 time stamps in a 1-D array")
        if pos.ndim != 2 or pos.shape[0] != t_arr.size or pos.shape[1] not in (2, 3):
            raise DataError(f"drive positions must have shape ({t_arr.size}, 2|3), got {pos.shape}")
        if time_unit == "ns":
            t_s = (t_arr.astype(np.int64) - int(t_arr[0])).astype(float) * 1e-9
        else:
            t_s = t_arr.astype(float)
        if not np.all(np.isfinite(t_s)) or not np.all(np.isfinite(pos)):
            raise DataError("drive times and positions must be finite")
        if np.any(np.diff(t_s) <= 0):
            raise DataError("drive time stamps must be strictly increasing")
        if pos.shape[1] == 2:
            pos = np.concatenate([pos, np.zeros((pos.shape[0], 1))], axis=1)
        return cls(t_s=t_s, plane_m=pos, period_s=period_s, settle_time_s=settle_time_s)

    def contact_plane_m(self, t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        return np.stack([np.interp(t, self.t_s, self.plane_m[:, k]) for k in range(3)], axis=-1)

    def radius_m(self, t_s: np.ndarray) -> np.ndarray:
        p = self.contact_plane_m(t_s)
        return np.hypot(p[..., 0], p[..., 1])

    def phase_rad(self, t_s: np.ndarray) -> np.ndarray:
        p = self.contact_plane_m(np.atleast_1d(t_s))
        return np.unwrap(np.arctan2(p[..., 1], p[..., 0]))


@dataclass(frozen=True)
class DriveArrays:
    """The drive sampled at every sub-step time t_k = t0 + k h, k = 0..n (world frame)."""

    t0_s: float
    substep_s: float
    contact_m: np.ndarray  # (n + 1, 3) world positions of the contact (jitter included)
    rest_radius_m: np.ndarray  # (n + 1,) e(t) for the tether rest lengths
    xi_rand: np.ndarray  # (n,) stochastic damping factor per sub-step (ones without noise)

    @property
    def n_substeps(self) -> int:
        return self.xi_rand.shape[0]


def plane_positions(drive: object, t_s: np.ndarray) -> np.ndarray:
    """Rotation-plane coordinates (n, 3) of the contact for a duck-typed drive."""
    if hasattr(drive, "contact_plane_m"):
        return np.asarray(drive.contact_plane_m(t_s), dtype=float)
    if hasattr(drive, "radius_m") and hasattr(drive, "phase_rad"):
        r = np.asarray(drive.radius_m(t_s), dtype=float) * np.ones_like(t_s)
        phi = np.asarray(drive.phase_rad(t_s), dtype=float) * np.ones_like(t_s)
        return np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros_like(r)], axis=-1)
    raise ConfigError(
        "a drive needs radius_m(t) and phase_rad(t), or contact_plane_m(t); "
        f"got {type(drive).__name__}"
    )


def ou_draws(
    n: int,
    substep_s: float,
    sigma_m: float,
    tau_s: float,
    seed: int,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The seeded draws of an OU jitter: start state (3,), unit normals (n, 3) (into ``out``
    when given), a and kick."""
    rng = np.random.default_rng(seed)
    a, kick = ou_coefficients(substep_s, sigma_m, tau_s)
    state = sigma_m * rng.standard_normal(3)
    noise = rng.standard_normal((n, 3), out=out)
    return state, noise, a, kick


def ou_coefficients(substep_s: float, sigma_m: float, tau_s: float) -> tuple[float, float]:
    """(a, kick) of the OU recursion s_{k+1} = a s_k + kick N(0, 1), stationary std sigma."""
    a = math.exp(-substep_s / tau_s)
    return a, sigma_m * math.sqrt(1.0 - a * a)


DAMPING_SEED_TAG = 1  # a seed's damping draws: default_rng([seed, 1])
JITTER_SEED_OFFSET = 7919  # a seed's contact jitter: default_rng(seed + 7919)


def damping_rng(seed: int) -> np.random.Generator:
    """The generator of one seed's stochastic damping draws."""
    return np.random.default_rng([seed, DAMPING_SEED_TAG])


def damping_sigma(params: SimParams, substep_s: float) -> tuple[float, float]:
    """(sigma of log xi_rand per sub-step, the cap on xi_rand so xi xi_rand <= 1)."""
    return (params.damping_noise_per_sqrt_s * math.sqrt(substep_s),
            1.0 / params.velocity_factor(substep_s))  # fmt: skip


def ou_jitter(n: int, substep_s: float, sigma_m: float, tau_s: float, seed: int) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck jitter (n, 3) with std ``sigma_m`` and time scale ``tau_s``."""
    return ou_recursion(*ou_draws(n, substep_s, sigma_m, tau_s, seed))


def damping_noise(
    params: SimParams,
    seed: int,
    n_substeps: int,
    substep_s: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The stochastic damping factor xi_rand (n,) (into ``out`` when given), capped so
    xi xi_rand never amplifies."""
    sig, cap = damping_sigma(params, substep_s)
    xi_rand = damping_rng(seed).standard_normal(n_substeps, out=out)
    xi_rand *= sig
    np.exp(xi_rand, out=xi_rand)
    return np.minimum(xi_rand, cap, out=xi_rand)


def drive_noise(
    params: SimParams, seed: int, n_substeps: int, substep_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One seed's noise: OU contact jitter (n+1, 3) in plane coordinates and xi_rand (n,)."""
    jit = ou_jitter(
        n_substeps + 1, substep_s, params.contact_jitter_m, params.contact_jitter_tau_s,
        seed=jitter_seed(seed),
    )  # fmt: skip
    return jit, damping_noise(params, seed, n_substeps, substep_s)


def jitter_seed(seed: int) -> int:
    return int(seed) + JITTER_SEED_OFFSET


def sample_drive(
    params: SimParams,
    drive: object,
    t0_s: float,
    n_substeps: int,
    *,
    seed: int = 0,
    noise: bool | None = None,
    substep_s: float | None = None,
) -> DriveArrays:
    """Sample ``drive`` at t0 + k h (k = 0..n) into world-frame arrays for the kernels."""
    if n_substeps < 1:
        raise ConfigError(f"need at least one sub-step, got {n_substeps}")
    h = params.substep_s if substep_s is None else substep_s
    noisy = params.noise if noise is None else noise
    t = t0_s + h * np.arange(n_substeps + 1)
    plane = plane_positions(drive, t)
    if plane.shape != (t.size, 3):
        raise ConfigError(
            f"drive returned positions of shape {plane.shape}, expected ({t.size}, 3)"
        )
    if params.rest_follow == "radius":
        rest = np.hypot(plane[:, 0], plane[:, 1])
    elif params.rest_follow == "initial":
        p0 = plane_positions(drive, np.array([0.0]))
        rest = np.full(t.size, float(np.hypot(p0[0, 0], p0[0, 1])))
    else:  # "center": the contact is the fabric centre
        rest = np.zeros(t.size)
    xi_rand = np.ones(n_substeps)
    if noisy:
        jit, xi_rand = drive_noise(params, seed, n_substeps, h)
        plane = plane + jit
    world = plane @ params.basis  # rows e1, e2, n
    if not np.all(np.isfinite(world)):
        raise DataError("the drive produced non-finite contact positions")
    return DriveArrays(
        t0_s=float(t0_s), substep_s=h, contact_m=world, rest_radius_m=rest, xi_rand=xi_rand
    )
