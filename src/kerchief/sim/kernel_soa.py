"""Structure-of-arrays batch support: the per-lane parameter rows, noise and contact filling.

Every state array ends in the rollout axis (x, v: (8, 3, W); contact: (n+1, 3, W)); the
sub-step itself is generated per spring topology in :mod:`kerchief.sim.kernel_fused` (the
physics and operation order of :func:`kerchief.sim.kernel_numba.integrate_one` without
collisions). Here: the rows of the per-lane parameter matrix, the compiled noise draws (the
NumPy reference's numbers) and the contact fill in the chunked layout.
"""

from __future__ import annotations

import math

import numba as nb

# rows of the per-lane parameter matrix (NL, W)
L_MASS, L_KS, L_KC, L_C, L_XI = range(5)
N_LANE = 5


@nb.njit(cache=True, error_model="numpy")
def lane_draws(jit_rng, damp_rng, sigma_m, damp_sigma, damp_cap, jit0, jit_noise, xi_rand):
    """One lane's noise, compiled, in the order and with the arithmetic of the NumPy draws
    (``drive.ou_draws`` from ``jit_rng``, ``drive.damping_noise`` from ``damp_rng``): the OU
    start jit0 (3,), its unit normals jit_noise (n+1, 3), the damping factors xi_rand (n,)."""
    for j in range(3):
        jit0[j] = sigma_m * jit_rng.standard_normal()
    for k in range(jit_noise.shape[0]):
        for j in range(3):
            jit_noise[k, j] = jit_rng.standard_normal()
    for k in range(xi_rand.shape[0]):
        xi_rand[k] = min(math.exp(damp_rng.standard_normal() * damp_sigma), damp_cap)


@nb.njit(cache=True, parallel=True, error_model="numpy")
def fill_contact(plane, drive_of, jit0, jit_noise, ou_a, ou_kick, basis, out):
    """Per-lane world contact positions in the chunked layout ``out`` (C, n+1, 3, W).

    plane: (D, n+1, 3) noise-free rotation-plane positions of the distinct drives; lane b
    reads ``plane[drive_of[b]]`` plus, when ``jit_noise`` has lanes, the OU jitter s_0 =
    jit0[b], s_{k+1} = a s_k + kick noise[k] (the recursion of ``drive.ou_jitter``).
    """
    n1 = plane.shape[1]
    w_n = out.shape[3]
    noisy = jit_noise.shape[0] > 0
    for b in nb.prange(drive_of.shape[0]):
        ci, w = b // w_n, b % w_n
        g = drive_of[b]
        s0, s1, s2 = jit0[b, 0], jit0[b, 1], jit0[b, 2]
        a, kick = ou_a[b], ou_kick[b]
        for k in range(n1):
            p0 = plane[g, k, 0] + s0
            p1 = plane[g, k, 1] + s1
            p2 = plane[g, k, 2] + s2
            for j in range(3):
                out[ci, k, j, w] = p0 * basis[0, j] + p1 * basis[1, j] + p2 * basis[2, j]
            if noisy:
                s0 = a * s0 + kick * jit_noise[b, k, 0]
                s1 = a * s1 + kick * jit_noise[b, k, 1]
                s2 = a * s2 + kick * jit_noise[b, k, 2]
