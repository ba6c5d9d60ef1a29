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

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

import numba as nb
import numpy as np

from kerchief.errors import ConfigError
from kerchief.sim.drive import (
    DAMPING_SEED_TAG,
    JITTER_SEED_OFFSET,
    damping_sigma,
    ou_coefficients,
    plane_positions,
    sample_drive,
)
from kerchief.sim.kernel_fused import fused_kernels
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
    SETTLE_GAMMA_PER_S,
    SETTLE_MIN_DAMPING,
    flat_starts,
    initial_state,
    n_substeps_for,
    poincare_indices,
    record_indices,
)
from kerchief.sim.unfolding import particle_unfolding

CHUNK = 32  # rollouts per per-rollout kernel call (collisions): bounds the drives' memory
# rollouts side by side in one chunk, a literal of the generated kernel: 16 float64 lanes ran
# 55-60 ns per lane-sub-step (64 the same); 8 is under LLVM's smallest vectorised trip count
FUSED_LANES = {np.dtype(np.float64): 16, np.dtype(np.float32): 32}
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


def _lane_matrix(params: Sequence[SimParams], settle: bool) -> np.ndarray:
    lane = np.empty((N_LANE, len(params)))
    for b, p in enumerate(params):
        lane[L_MASS, b] = p.particle_mass_kg
        lane[L_KS, b] = p.k_tension_n_m
        lane[L_KC, b] = p.k_compression_n_m
        c = p.spring_damping_n_s_m
        lane[L_C, b] = max(c, SETTLE_MIN_DAMPING) if settle else c
        h = p.substep_s
        lane[L_XI, b] = math.exp(-SETTLE_GAMMA_PER_S * h) if settle else p.velocity_factor(h)
    return lane


def _chunking(b_n: int, dt: np.dtype) -> tuple[int, int]:
    """(lanes per chunk, chunks) for b_n rollouts: the generated kernel's fixed width."""
    w = FUSED_LANES[np.dtype(dt)]
    return w, -(-b_n // w)


def _kernel(params: SimParams, dt: np.dtype, shared_rest: bool, filled: bool = False):
    """The parallel chunk kernel generated for these parameters' springs and dtype's width
    (``shared_rest``: the tethers' rest lengths from one table, see ``tether_rest``;
    ``filled``: the one that fills the contact itself, block by block)."""
    si, sj, _ = params.springs
    kernels = fused_kernels(si, sj, N_PARTICLES, FUSED_LANES[np.dtype(dt)], shared_rest)
    return kernels[2 if filled else 1]


def tether_rest(e: np.ndarray, mat: np.ndarray, dt: np.dtype) -> np.ndarray:
    """Tether rest lengths (len(e), 8) of material points ``mat`` (8, 2) with the contact at
    material point (e, 0): the kernel's own sqrt((e - m_x)^2 + m_y^2), in its dtype."""
    e, mat = np.asarray(e, dt)[:, None], np.asarray(mat, dt)
    ex = e - mat[:, 0]
    return np.ascontiguousarray(np.sqrt(ex * ex + mat[:, 1] * mat[:, 1]))


def _rest_table(e_lanes: np.ndarray, mat: np.ndarray, dt: np.dtype) -> np.ndarray | None:
    """One tether table for every lane when they all share the rest radii ``e_lanes`` (B, m)
    and material ``mat`` (B, 8, 2), else None."""
    if (e_lanes == e_lanes[0]).all() and (mat == mat[0]).all():
        return tether_rest(e_lanes[0], mat[0], dt)
    return None


def _no_table(dt: np.dtype) -> np.ndarray:
    return np.zeros((0, N_PARTICLES), dt)


def _run_group(params, drives, seeds, n, rec_idx, noisy, dt, out_x, out_v):
    """One SoA call over len(params) lanes: x, v at rec_idx into ``out_x``, ``out_v``
    (B padded to whole chunks, n_rec, 8, 3; the padding lanes' rows are scratch);
    ``dt``: the kernel's float dtype (the drive, noise and results stay float64)."""
    b_n = len(params)
    p0 = params[0]
    h = p0.substep_s
    w, n_chunks = _chunking(b_n, dt)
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
    # the damping factors in the chunked layout (C, n, W); the contact is filled in the kernel
    xi_c = np.empty((n_chunks, n, w), dt) if noisy else np.ones((n_chunks, n, w), dt)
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
    if noisy:
        log_xi = np.empty((n, w))  # one chunk's damping logarithms, float64 like the reference's
        for ci in range(n_chunks):
            sl = slice(ci * w, (ci + 1) * w)
            jitter_start(jit_st[sl], coef[0, sl], s0[ci])
            damping_logs(damp_st[sl], coef[3, sl], log_xi)
            np.exp(log_xi, out=log_xi)  # NumPy's vectorised exp, as drive.damping_noise takes it
            np.minimum(log_xi, coef[4, sl], out=xi_c[ci], casting="same_kind")

    def chunked(a):  # (B, ...) -> (C, ..., W): lanes last and contiguous
        a = a.reshape(n_chunks, w, *a.shape[1:])
        return np.ascontiguousarray(np.moveaxis(a, 1, -1), dtype=dt)

    n_settle = int(round(p0.settle_s / h)) if p0.initial_state == "drape" else 0
    grav, h = p0.gravity_vec_m_s2.astype(dt), dt.type(h)
    rest_c, mat_c = chunked(rest), chunked(mat)
    v = np.zeros_like(x)
    if n_settle > 0:  # hang still with the contact held at its first, noise-free position
        x, v = _settled(params, seeds, x, rest, mat, plane_stack[drive_of, 0],
                        rest_stack[drive_of, 0], n_settle, grav, h)  # fmt: skip
    xc, vc = chunked(x), chunked(v)
    # recorded lanes first, float64, by the kernel itself: no transposing copy afterwards
    out_x, out_v = (a.reshape(n_chunks, w, *a.shape[1:]) for a in (out_x, out_v))
    table = _rest_table(rest_stack[np.unique(drive_of)], mat, dt)
    filled = _kernel(p0, dt, table is not None, filled=True)

    def by_chunk(a):  # (..., B) -> (C, W) rows
        return np.ascontiguousarray(a.reshape(n_chunks, w, *a.shape[1:]))

    filled(xc, vc, plane_stack, rest_stack, by_chunk(drive_of), p0.basis, noisy,
           by_chunk(jit_st), by_chunk(coef[1]), by_chunk(coef[2]), s0, xi_c,
           chunked(_lane_matrix(params, False).T), grav, rest_c, mat_c,
           _no_table(dt) if table is None else table, h, rec_idx, out_x, out_v)  # fmt: skip


SETTLE_CACHE = 4096  # settled lane states kept: the fit's evaluations reuse their seeds
_SETTLED: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
# fields the settling does not read: lanes that differ only in these hang the same
_NOT_SETTLING = ("gamma_per_s", "xi_per_substep", "damping_mode", "noise",
                 "damping_noise_per_sqrt_s", "contact_jitter_m", "contact_jitter_tau_s",
                 "restitution", "momentum_loss")  # fmt: skip
_DEFAULTS = {f.name: f.default for f in fields(SimParams) if f.name in _NOT_SETTLING}


class _Hashed:
    """A settling's parameters with their hash taken once (a frozen dataclass hashes every
    field on every lookup, and each lane's key is looked up several times)."""

    __slots__ = ("params", "_hash")

    def __init__(self, params: SimParams) -> None:
        self.params, self._hash = params, hash(params)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Hashed) and self.params == other.params


def _settle_key(p: SimParams) -> _Hashed:
    c = max(p.spring_damping_n_s_m, SETTLE_MIN_DAMPING)  # the settling's damping
    return _Hashed(replace(p, spring_damping_n_s_m=c, **_DEFAULTS))


def _settled(params, seeds, x, rest, mat, plane0, e0, n_settle, grav, h):
    """States (x, v), (B, 8, 3) in the kernel's dtype, of lanes hung still for ``n_settle``
    sub-steps from their flat starts ``x`` with the contact held at ``plane0`` (rest radius
    ``e0``). A lane's settling is a function of its settling fields, start and seed, so each
    distinct one runs once, side by side with the others, and is kept (:data:`SETTLE_CACHE`
    lanes, least recently used dropped): bit for bit what the settling gives."""
    dt = np.dtype(grav.dtype)
    memo: dict[int, _Hashed] = {}
    keys = []
    rows, e0s = plane0.tolist(), e0.tolist()
    for b, (p, s) in enumerate(zip(params, seeds, strict=True)):
        if id(p) not in memo:
            memo[id(p)] = _settle_key(p)
        keys.append((dt.str, memo[id(p)], tuple(rows[b]), e0s[b], int(s)))
    got = {k: _SETTLED[k] for k in keys if k in _SETTLED}
    first = {}
    for b, k in enumerate(keys):
        if k not in got:
            first.setdefault(k, b)
    if first:
        sub = list(first.values())
        w, n_chunks = _chunking(len(sub), dt)
        sub += [sub[0]] * (n_chunks * w - len(sub))

        def chunked(a):  # (B, ...) -> (C, ..., W) for the lanes to settle
            a = a[sub].reshape(n_chunks, w, *a.shape[1:])
            return np.ascontiguousarray(np.moveaxis(a, 1, -1), dtype=dt)

        xc, vc = chunked(x), np.zeros((n_chunks, N_PARTICLES, 3, w), dt)
        held = chunked((plane0 @ params[0].basis)[:, None])  # (C, 1, 3, W)
        out = np.zeros((n_chunks, w, 1, N_PARTICLES, 3))
        table = _rest_table(e0[sub][:, None], mat[sub], dt)  # the held contact: one row
        many = _kernel(params[0], dt, table is not None)
        many(xc, vc, held, chunked(e0[:, None]), np.ones((n_chunks, n_settle, w), dt), True,
             chunked(_lane_matrix(params, True).T), grav, chunked(rest), chunked(mat),
             _no_table(dt) if table is None else table, h, np.zeros(0, np.int64), out,
             out)  # fmt: skip
        xs = np.moveaxis(xc, -1, 1).reshape(-1, N_PARTICLES, 3)
        vs = np.moveaxis(vc, -1, 1).reshape(-1, N_PARTICLES, 3)
        for i, k in enumerate(first):
            got[k] = (xs[i].copy(), vs[i].copy())
    for k in keys:  # most recently used last
        _SETTLED[k] = got[k]
        _SETTLED.move_to_end(k)
    while len(_SETTLED) > SETTLE_CACHE:
        _SETTLED.popitem(last=False)
    return np.stack([got[k][0] for k in keys]), np.stack([got[k][1] for k in keys])


def clear_settled() -> None:
    """Forget every settled lane state (a bench timing the settling itself)."""
    _SETTLED.clear()


def advance_lanes(params: SimParams, arrays, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """States (B, 48) after ``arrays.n_substeps`` of one noise-free sampled drive from B
    starting states x, v (B, 8, 3): the period map's batch, through the SoA kernel."""
    b_n = x.shape[0]
    w, n_chunks = _chunking(b_n, np.float64)
    lanes = n_chunks * w
    n = arrays.n_substeps

    def chunked(a):
        a = np.concatenate([a, np.repeat(a[:1], lanes - b_n, axis=0)])
        a = a.reshape(n_chunks, w, *a.shape[1:])
        return np.ascontiguousarray(np.moveaxis(a, 1, -1))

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
    _kernel(params, np.float64, True)(
             xc, vc, one(arrays.contact_m), one(arrays.rest_radius_m), one(arrays.xi_rand),
             False, lane, params.gravity_vec_m_s2, one(rest),
             one(params.material_xy_m), table, arrays.substep_s, np.array([n], np.int64),
             out_x, out_v)  # fmt: skip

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
) -> tuple[np.ndarray, np.ndarray]:
    """Lane b: ``params[b]`` on ``drives[b]`` from the seeded start of ``seeds[b]`` over
    ``n_substeps``; positions and velocities at sub-steps ``rec_idx``, (B, n_rec, 8, 3) each.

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
    if params[0].collisions:
        if dt != np.float64:
            raise ConfigError("collisions run in float64 only; use precision='float64'")
        return _collision_lanes(params, drives, seeds, n_substeps, rec_idx, noisy)
    # every group's kernel records straight into one array (no concatenation afterwards)
    b_n, w = len(params), FUSED_LANES[dt]
    out_x = np.empty((-(-b_n // w) * w, rec_idx.size, N_PARTICLES, 3))
    out_v = np.empty_like(out_x)
    for lo in range(0, b_n, GROUP_LANES):  # GROUP_LANES: whole chunks of either width
        sl = slice(lo, lo + GROUP_LANES)
        hi = lo + -(-len(params[sl]) // w) * w
        _run_group(params[sl], drives[sl], seeds[sl], n_substeps, rec_idx, noisy, dt,
                   out_x[lo:hi], out_v[lo:hi])  # fmt: skip
    return out_x[:b_n], out_v[:b_n]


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
    out_x, out_v = rollout_lanes([params] * b, [drive] * b, seeds, n, all_idx, noise=noise,
                                 precision=precision)  # fmt: skip
    where_rec = np.searchsorted(all_idx, rec)
    where_p = np.searchsorted(all_idx, pidx)
    states = np.concatenate(
        [
            out_x[:, where_p].reshape(b, pidx.size, 3 * N_PARTICLES),
            out_v[:, where_p].reshape(b, pidx.size, 3 * N_PARTICLES),
        ],
        axis=2,
    )
    h = params.substep_s
    return RolloutBatch(
        seeds=seeds,
        t_s=rec * h,
        unfolding=particle_unfolding(out_x[:, where_rec], params.basis, params.unfolded_area_m2),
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
