"""Many rollouts at once (noise seeds, parameter grids) through the parallel Numba kernel."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kerchief.sim.drive import sample_drive
from kerchief.sim.kernel_numba import collision_pairs, integrate_many, pack_params
from kerchief.sim.params import N_PARTICLES, SimParams
from kerchief.sim.rollout import (
    initial_state,
    n_substeps_for,
    poincare_indices,
    record_indices,
)
from kerchief.sim.unfolding import particle_unfolding

CHUNK = 32  # rollouts per kernel call: bounds the memory of the sampled drives


@dataclass
class RolloutBatch:
    """Unfolding series and Poincaré states of B rollouts sharing one parameter set."""

    seeds: np.ndarray
    t_s: np.ndarray
    unfolding: np.ndarray  # (B, n_rec)
    poincare_t_s: np.ndarray
    poincare_states: np.ndarray  # (B, n_p, 48)
    period_s: float | None

    def final_unfolding(self) -> np.ndarray:
        """Mean unfolding over the last drive period of every rollout, shape (B,)."""
        window = self.period_s or 1.0
        sel = self.t_s >= self.t_s[-1] - window + 1e-12
        return self.unfolding[:, sel].mean(axis=1)


def rollout_batch(
    params: SimParams,
    drive: object,
    duration_s: float,
    seeds: Sequence[int],
    *,
    record_hz: float = 30.0,
    noise: bool | None = None,
) -> RolloutBatch:
    """``len(seeds)`` rollouts of one drive; each seed fixes its start jitter and its noise."""
    seeds = np.asarray(list(seeds), dtype=np.int64)
    n = n_substeps_for(params, duration_s)
    rec = record_indices(params, n, record_hz)
    pidx, period = poincare_indices(drive, params, n)
    all_idx = np.union1d(rec, pidx)
    si, sj, rest = params.springs
    pp, pa, pb = collision_pairs(params)
    prm = pack_params(params)
    out_all = np.zeros((seeds.size, all_idx.size, N_PARTICLES, 3))
    vel_p = np.zeros((seeds.size, pidx.size, N_PARTICLES, 3))
    noisy = params.noise if noise is None else noise
    for lo in range(0, seeds.size, CHUNK):
        chunk = seeds[lo : lo + CHUNK]
        b = chunk.size
        if noisy:
            arrays = [sample_drive(params, drive, 0.0, n, seed=int(s), noise=True) for s in chunk]
        else:  # one shared drive for every rollout
            arrays = [sample_drive(params, drive, 0.0, n, noise=False)]
        d = np.stack([a.contact_m for a in arrays])
        e = np.stack([a.rest_radius_m for a in arrays])
        xi = np.stack([a.xi_rand for a in arrays])
        drive_of = np.arange(b, dtype=np.int64) if noisy else np.zeros(b, np.int64)
        starts = [initial_state(params, drive, int(s)) for s in chunk]
        x = np.stack([s[0] for s in starts])
        v = np.stack([s[1] for s in starts])
        out_x = np.zeros((b, all_idx.size, N_PARTICLES, 3))
        out_v = np.zeros_like(out_x)
        integrate_many(x, v, d, e, xi, drive_of, prm, si, sj, rest, params.material_xy_m,
                       pp, pa, pb, all_idx, out_x, out_v)  # fmt: skip
        out_all[lo : lo + b] = out_x
        vel_p[lo : lo + b] = out_v[:, np.searchsorted(all_idx, pidx)]
    where_rec = np.searchsorted(all_idx, rec)
    where_p = np.searchsorted(all_idx, pidx)
    pos = out_all[:, where_rec]
    states = np.concatenate(
        [
            out_all[:, where_p].reshape(seeds.size, pidx.size, 3 * N_PARTICLES),
            vel_p.reshape(seeds.size, pidx.size, 3 * N_PARTICLES),
        ],
        axis=2,
    )
    h = params.substep_s
    return RolloutBatch(
        seeds=seeds,
        t_s=rec * h,
        unfolding=particle_unfolding(pos, params.basis, params.unfolded_area_m2),
        poincare_t_s=pidx * h,
        poincare_states=states,
        period_s=period,
    )
