"""The chunked lane layout the batch kernels run on, shared by the batch and its settling.

A chunk is exactly :data:`FUSED_LANES` rollouts side by side, every array ending in the lane
axis (x, v: (C, 8, 3, W)); the kernel is the one generated for the spring topology and that
width (:mod:`kerchief.sim.kernel_fused`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from kerchief.sim.kernel_fused import fused_kernels
from kerchief.sim.kernel_soa import L_C, L_KC, L_KS, L_MASS, L_XI, N_LANE
from kerchief.sim.params import N_PARTICLES, SimParams
from kerchief.sim.rollout import SETTLE_GAMMA_PER_S, SETTLE_MIN_DAMPING

# rollouts side by side in one chunk, a literal of the generated kernel: 16 float64 lanes ran
# 55-60 ns per lane-sub-step (64 the same); 8 is under LLVM's smallest vectorised trip count
FUSED_LANES = {np.dtype(np.float64): 16, np.dtype(np.float32): 32}
# multiply-adds fused into FMAs: float32 only (float64 stays equal to the NumPy reference bit
# for bit per operation); 16.0 -> 14.1 ns a float32 lane-sub-step
CONTRACT = {np.dtype(np.float64): False, np.dtype(np.float32): True}


def chunking(b_n: int, dt: np.dtype) -> tuple[int, int]:
    """(lanes per chunk, chunks) for b_n rollouts: the generated kernel's fixed width."""
    w = FUSED_LANES[np.dtype(dt)]
    return w, -(-b_n // w)


def to_chunks(a: np.ndarray, w: int, dt: np.dtype) -> np.ndarray:
    """(B, ...) -> (B / w, ..., w) in ``dt``: lanes last and contiguous (B a multiple of w)."""
    a = a.reshape(-1, w, *a.shape[1:])
    return np.ascontiguousarray(np.moveaxis(a, 1, -1), dtype=dt)


def lane_matrix(params: Sequence[SimParams], settle: bool) -> np.ndarray:
    """The per-lane parameter rows (N_LANE, B) of :mod:`kerchief.sim.kernel_soa`; ``settle``:
    the hanging's damping (at least SETTLE_MIN_DAMPING, velocity factor of SETTLE_GAMMA)."""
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


def chunk_kernel(params: SimParams, dt: np.dtype, shared_rest: bool, filled: bool = False):
    """The parallel chunk kernel generated for these parameters' springs and dtype's width
    (``shared_rest``: the tethers' rest lengths from one table, see :func:`tether_rest`;
    ``filled``: the one that fills the contact itself, block by block)."""
    si, sj, _ = params.springs
    dt = np.dtype(dt)
    kernels = fused_kernels(si, sj, N_PARTICLES, FUSED_LANES[dt], shared_rest, CONTRACT[dt])
    return kernels[2 if filled else 1]


def tether_rest(e: np.ndarray, mat: np.ndarray, dt: np.dtype) -> np.ndarray:
    """Tether rest lengths (len(e), 8) of material points ``mat`` (8, 2) with the contact at
    material point (e, 0): the kernel's own sqrt((e - m_x)^2 + m_y^2), in its dtype."""
    e, mat = np.asarray(e, dt)[:, None], np.asarray(mat, dt)
    ex = e - mat[:, 0]
    return np.ascontiguousarray(np.sqrt(ex * ex + mat[:, 1] * mat[:, 1]))


def rest_table(e_lanes: np.ndarray, mat: np.ndarray, dt: np.dtype) -> np.ndarray:
    """One tether table for every lane when they all share the rest radii ``e_lanes`` (B, m)
    and material ``mat`` (B, 8, 2), else an empty one (the kernel then takes the roots)."""
    if (e_lanes == e_lanes[0]).all() and (mat == mat[0]).all():
        return tether_rest(e_lanes[0], mat[0], dt)
    return np.zeros((0, N_PARTICLES), dt)
