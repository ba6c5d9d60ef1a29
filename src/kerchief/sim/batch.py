"""Many rollouts at once (noise seeds, parameter sets, drives) through the SoA Numba kernel.

:func:`rollout_lanes` is the general form: lane b runs ``params[b]`` on ``drives[b]`` with
``seeds[b]``, settling and noise included, in chunks of :data:`FUSED_LANES` rollouts laid
side by side (the kernel generated for the spring topology, :mod:`kerchief.sim.kernel_fused`;
noise and contact from :mod:`kerchief.sim.kernel_soa`), chunks in parallel. Lanes share the structural
fields (sub-step, topology, tether rule, start, frame, gravity); physical constants (mass,
k_s, k_c, c, gamma, tip radius, noise levels) may differ per lane. Collisions run through the
per-rollout kernel (``integrate_many``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from kerchief.errors import ConfigError
from kerchief.sim.chunks import (
    FUSED_LANES,
    chunk_kernel,
    chunking,
    lane_matrix,
    rest_table,
    tether_rest,
    to_chunks,
)
from kerchief.sim.drive import (
    DAMPING_SEED_TAG,
    JITTER_SEED_OFFSET,
    damping_sigma,
    ou_coefficients,
    plane_positions,
    sample_drive,
)
from kerchief.sim.kernel_numba import collision_pairs, integrate_many, pack_params
from kerchief.sim.kernel_soa import (
    L_C,
    L_KC,
    L_KS,
    L_MASS,
    L_XI,
    N_LANE,
    damping_logs,
    jitter_start,
)
from kerchief.sim.params import N_PARTICLES, SimParams
from kerchief.sim.pcg64 import seed_states
from kerchief.sim.rollout import (
    flat_starts,
    initial_state,
    n_substeps_for,
    poincare_indices,
    record_indices,
)
from kerchief.sim.settle import settled_states
from kerchief.sim.unfolding import unfolding_at

GROUP_LANES = 128  # rollouts per SoA call: bounds the memory of the per-lane drives
# fields every lane of one SoA call must share
STRUCTURAL = ("substep_s", "bending_springs", "rest_follow", "initial_state", "settle_s",
              "spin_axis", "plane_x", "gravity_m_s2", "collisions")  # fmt: skip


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


def _check_lanes(params: Sequence[SimParams]) -> None:
    first = params[0]
    for p in params[1:]:
        if p is first:  # the usual batch: one parameter set in every lane
            continue
        for name in STRUCTURAL:
            if getattr(p, name) != getattr(first, name):
                raise ConfigError(
                    f"batched rollouts must share sim parameter {name} "
                    f"({getattr(first, name)!r} vs {getattr(p, name)!r})"
                )


def _run_group(params, drives, seeds, n, rec, noisy, dt, out_x, out_v, xi_c):
    """One SoA call over len(params) lanes: x, v at ``rec`` = (rec_idx, v_row) into
    ``out_x``, ``out_v`` (v of record r into row v_row[r], none where < 0)
    (B padded to whole chunks, n_rec, 8, 3; the padding lanes' rows are scratch);
    ``dt``: the kernel's float dtype (the drive, noise and results stay float64); ``xi_c``
    (C, n, W): scratch for the damping factors, shared by the groups of one batch."""
    b_n = len(params)
    p0 = params[0]
    h = p0.substep_s
    w, n_chunks = chunking(b_n, dt)
    pad = n_chunks * w - b_n  # pad with copies of lane 0 (results dropped)
    params = list(params) + [params[0]] * pad
    drives = list(drives) + [drives[0]] * pad
    seeds = [int(s) for s in seeds] + [int(seeds[0])] * pad
    lanes = len(params)
    index: dict[int, int] = {}
    planes, rests = [], []
    for d in drives:
        if id(d) not in index:
            index[id(d)] = len(planes)
            arr = sample_drive(p0, d, 0.0, n, noise=False)
            planes.append(plane_positions(d, h * np.arange(n + 1)))
            rests.append(arr.rest_radius_m)
    drive_of = np.array([index[id(d)] for d in drives], np.int64)
    rest = np.empty((lanes, p0.springs[2].size))
    mat = np.empty((lanes, N_PARTICLES, 2))
    coef = np.zeros((5, lanes))  # sigma_m, OU a, OU kick, damping sigma, damping cap
    jitter = np.empty(lanes)
    for b, p in enumerate(params):
        if noisy:
            coef[0, b] = p.contact_jitter_m
            coef[1:3, b] = ou_coefficients(h, p.contact_jitter_m, p.contact_jitter_tau_s)
            coef[3:, b] = damping_sigma(p, h)
        rest[b] = p.springs[2]
        mat[b] = p.material_xy_m
        jitter[b] = p.initial_jitter_m
    # PCG64 states of the seeds' generators, seeded inline; the noise-free lanes draw nothing
    seed_arr = np.array(seeds, np.int64)
    jit_st = seed_states(seed_arr, JITTER_SEED_OFFSET)
    damp_st = seed_states(seed_arr, tag=DAMPING_SEED_TAG)
    x = flat_starts(p0, mat, jitter, np.stack([planes[g][0] for g in drive_of]), seed_arr)
    plane_stack, rest_stack = np.stack(planes), np.stack(rests)
    s0 = np.zeros((n_chunks, 3, w))  # each lane's OU jitter at sub-step 0
    xi_c = xi_c[:n_chunks]  # the damping factors in the chunked layout (C, n, W)
    if noisy:
        log_xi = np.empty((n, w))  # one chunk's damping logarithms, float64 like the reference's
        for ci in range(n_chunks):
            sl = slice(ci * w, (ci + 1) * w)
            jitter_start(jit_st[sl], coef[0, sl], s0[ci])
            damping_logs(damp_st[sl], coef[3, sl], log_xi)
            np.exp(log_xi, out=log_xi)  # NumPy's vectorised exp, as drive.damping_noise takes it
            np.minimum(log_xi, coef[4, sl], out=xi_c[ci], casting="same_kind")
    else:
        xi_c[:] = 1.0
    n_settle = int(round(p0.settle_s / h)) if p0.initial_state == "drape" else 0
    grav, h = p0.gravity_vec_m_s2.astype(dt), dt.type(h)
    v = np.zeros_like(x)
    if n_settle > 0:  # hang still with the contact held at its first, noise-free position
        x, v = settled_states(params, seeds, x, rest, mat, plane_stack[drive_of, 0],
                              rest_stack[drive_of, 0], n_settle, grav, h)  # fmt: skip
    # recorded lanes first, float64, by the kernel itself: no transposing copy afterwards
    out_x, out_v = (a.reshape(n_chunks, w, *a.shape[1:]) for a in (out_x, out_v))
    table = rest_table(rest_stack[np.unique(drive_of)], mat, dt)
    filled = chunk_kernel(p0, dt, table.size > 0, filled=True)

    def by_chunk(a):  # (..., B) -> (C, W) rows
        return np.ascontiguousarray(a.reshape(n_chunks, w, *a.shape[1:]))

    filled(to_chunks(x, w, dt), to_chunks(v, w, dt), plane_stack, rest_stack,
           by_chunk(drive_of), p0.basis, noisy, by_chunk(jit_st), by_chunk(coef[1]),
           by_chunk(coef[2]), s0, xi_c, to_chunks(lane_matrix(params, False).T, w, dt), grav,
           to_chunks(rest, w, dt), to_chunks(mat, w, dt), table, h, *rec, out_x, out_v)  # fmt: skip


def advance_lanes(params: SimParams, arrays, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """States (B, 48) after ``arrays.n_substeps`` of one noise-free sampled drive from B
    starting states x, v (B, 8, 3): the period map's batch, through the SoA kernel."""
    b_n = x.shape[0]
    w, n_chunks = chunking(b_n, np.float64)
    lanes = n_chunks * w
    n = arrays.n_substeps

    def chunked(a):
        return to_chunks(np.concatenate([a, np.repeat(a[:1], lanes - b_n, axis=0)]), w, a.dtype)

    def one(a):  # the same array in every lane: broadcast, then one contiguous copy
        a = np.asarray(a, dtype=float)[None, ..., None]
        return np.ascontiguousarray(np.broadcast_to(a, (n_chunks, *a.shape[1:-1], w)))

    pk = pack_params(params, arrays.substep_s)
    vals = np.empty(N_LANE)
    vals[L_MASS], vals[L_KS], vals[L_KC], vals[L_C], vals[L_XI] = pk[0], pk[1], pk[2], pk[3], pk[7]
    lane = one(vals)
    xc, vc = chunked(x), chunked(v)
    out_x = np.empty((n_chunks, w, 1, N_PARTICLES, 3))
    out_v = np.empty_like(out_x)
    rest = params.springs[2]
    table = tether_rest(arrays.rest_radius_m, params.material_xy_m, np.dtype(np.float64))
    chunk_kernel(params, np.float64, True)(
             xc, vc, one(arrays.contact_m), one(arrays.rest_radius_m), one(arrays.xi_rand),
             False, lane, params.gravity_vec_m_s2, one(rest),
             one(params.material_xy_m), table, arrays.substep_s, np.array([n], np.int64),
             np.zeros(1, np.int64), out_x, out_v, n)  # fmt: skip

    return np.concatenate([out_x.reshape(lanes, -1)[:b_n], out_v.reshape(lanes, -1)[:b_n]], axis=1)


def rollout_lanes(
    params: Sequence[SimParams],
    drives: Sequence[object],
    seeds: Sequence[int],
    n_substeps: int,
    rec_idx: np.ndarray,
    *,
    noise: bool | None = None,
    precision: str = "float64",
    v_at: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Lane b: ``params[b]`` on ``drives[b]`` from the seeded start of ``seeds[b]`` over
    ``n_substeps``; positions and velocities at sub-steps ``rec_idx``, (B, n_rec, 8, 3) each
    (``v_at``: only the velocities of records ``rec_idx[v_at]``, (B, len(v_at), 8, 3)).

    Drives shorter than ``n_substeps`` hold their last sample (records beyond their end are
    the cloth spinning on at that contact). ``noise`` None: the parameters' own switch.
    ``precision``: the kernel's arithmetic, "float64" (equal to the NumPy reference) or
    "float32" (16 lanes a vector; its error is bounded in tests/sim/test_sim_precision.py).
    """
    if not (len(params) == len(drives) == len(seeds) > 0):
        raise ConfigError("rollout_lanes needs as many drives and seeds as parameter sets (> 0)")
    dt = _precision(precision)
    _check_lanes(params)
    noisy = params[0].noise if noise is None else bool(noise)
    rec_idx = np.ascontiguousarray(rec_idx, dtype=np.int64)
    v_row = _velocity_rows(rec_idx.size, v_at)
    if params[0].collisions:
        if dt != np.float64:
            raise ConfigError("collisions run in float64 only; use precision='float64'")
        x, v = _collision_lanes(params, drives, seeds, n_substeps, rec_idx, noisy)
        return x, (v if v_at is None else v[:, np.asarray(v_at, np.int64)])
    # every group's kernel records straight into one array (no concatenation afterwards)
    b_n, w = len(params), FUSED_LANES[dt]
    out_x = np.empty((-(-b_n // w) * w, rec_idx.size, N_PARTICLES, 3))
    out_v = np.empty((out_x.shape[0], int((v_row >= 0).sum()), N_PARTICLES, 3))
    xi_c = np.empty((chunking(min(b_n, GROUP_LANES), dt)[1], n_substeps, w), dt)
    for lo in range(0, b_n, GROUP_LANES):  # GROUP_LANES: whole chunks of either width
        sl = slice(lo, lo + GROUP_LANES)
        hi = lo + -(-len(params[sl]) // w) * w
        _run_group(params[sl], drives[sl], seeds[sl], n_substeps, (rec_idx, v_row), noisy,
                   dt, out_x[lo:hi], out_v[lo:hi], xi_c)  # fmt: skip
    return out_x[:b_n], out_v[:b_n]


def _velocity_rows(n_rec: int, v_at: np.ndarray | None) -> np.ndarray:
    """Each record's row in the velocities returned (-1: not returned)."""
    if v_at is None:
        return np.arange(n_rec, dtype=np.int64)
    v_at = np.asarray(v_at, np.int64).ravel()
    if v_at.size and (v_at.min() < 0 or v_at.max() >= n_rec or np.unique(v_at).size < v_at.size):
        raise ConfigError(f"v_at must be distinct record positions in [0, {n_rec}), got {v_at}")
    rows = np.full(n_rec, -1, np.int64)
    rows[v_at] = np.arange(v_at.size)
    return rows


def _collision_lanes(params, drives, seeds, n, rec_idx, noisy):
    """The per-rollout kernel, one call per lane (collisions are not in the SoA kernel)."""
    out_x = np.zeros((len(params), rec_idx.size, N_PARTICLES, 3))
    out_v = np.zeros_like(out_x)
    for b, (p, d, s) in enumerate(zip(params, drives, seeds, strict=True)):
        a = sample_drive(p, d, 0.0, n, seed=int(s), noise=noisy)
        x0, v0 = initial_state(p, d, int(s))
        si, sj, rest = p.springs
        pp, pa, pb = collision_pairs(p)
        integrate_many(x0[None], v0[None], a.contact_m[None], a.rest_radius_m[None],
                       a.xi_rand[None], np.zeros(1, np.int64), pack_params(p), si, sj, rest,
                       p.material_xy_m, pp, pa, pb, rec_idx, out_x[b : b + 1],
                       out_v[b : b + 1])  # fmt: skip
    return out_x, out_v


def rollout_batch(
    params: SimParams,
    drive: object,
    duration_s: float,
    seeds: Sequence[int],
    *,
    record_hz: float = 30.0,
    noise: bool | None = None,
    precision: str = "float64",
) -> RolloutBatch:
    """``len(seeds)`` rollouts of one drive; each seed fixes its start jitter and its noise
    (``precision``: the kernel's, see :func:`rollout_lanes`)."""
    seeds = np.asarray(list(seeds), dtype=np.int64)
    n = n_substeps_for(params, duration_s)
    rec = record_indices(params, n, record_hz)
    pidx, period = poincare_indices(drive, params, n)
    all_idx = np.union1d(rec, pidx)
    b = seeds.size
    where_rec = np.searchsorted(all_idx, rec)
    where_p = np.searchsorted(all_idx, pidx)
    # velocities only where the Poincaré states need them (not 15 MB of them per 256 lanes)
    out_x, out_v = rollout_lanes([params] * b, [drive] * b, seeds, n, all_idx, noise=noise,
                                 precision=precision, v_at=where_p)  # fmt: skip
    states = np.concatenate(
        [
            out_x[:, where_p].reshape(b, pidx.size, 3 * N_PARTICLES),
            out_v.reshape(b, pidx.size, 3 * N_PARTICLES),
        ],
        axis=2,
    )
    h = params.substep_s
    return RolloutBatch(
        seeds=seeds,
        t_s=rec * h,
        unfolding=unfolding_at(out_x, where_rec, params.basis, params.unfolded_area_m2),
        poincare_t_s=pidx * h,
        poincare_states=states,
        period_s=period,
    )


PRECISIONS = ("float64", "float32")


def _precision(name: str) -> np.dtype:
    if name not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    return np.dtype(name)


def threads() -> int:
    """Threads the parallel kernels use."""
    return int(nb.get_num_threads())
