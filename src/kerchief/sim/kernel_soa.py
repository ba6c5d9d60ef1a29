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
import numpy as np

# rows of the per-lane parameter matrix (NL, W)
L_MASS, L_KS, L_KC, L_C, L_XI = range(5)
N_LANE = 5


BLOCK = 64  # sub-steps a lane fills before the next lane: the block's rows stay in L1


@nb.njit(cache=True, error_model="numpy")
def chunk_contact(planes, rests, drive_of, basis, noisy, jit_rngs, damp_rngs, sigma_m, ou_a,
                  ou_kick, damp_sigma, damp_cap, contact, e, xi_rand):  # fmt: skip
    """One chunk's world contact positions ``contact`` (n+1, 3, W), tether rest radii ``e``
    (n+1, W) and, when ``noisy``, its damping factors ``xi_rand`` (n, W), filled in blocks of
    :data:`BLOCK` sub-steps.

    Lane w rides drive ``drive_of[w]``: ``planes[.]`` (noise-free rotation-plane positions,
    (n+1, 3)) and ``rests[.]`` (the rest radius, (n+1,))
    plus, when noisy, the OU jitter of ``drive.ou_jitter``, s_0 = sigma_m N, s_{k+1} =
    a s_k + kick N, its normals drawn from ``jit_rngs[w]`` in the order of ``drive.ou_draws``
    (s_0's three, then three a sample), and the damping of ``drive.damping_noise`` from
    ``damp_rngs[w]``: the NumPy reference's numbers, with no array of normals in between.
    """
    n1 = contact.shape[0]
    w_n = contact.shape[2]
    s = np.zeros((3, w_n))
    if noisy:
        for w in range(w_n):
            for j in range(3):
                s[j, w] = sigma_m[w] * jit_rngs[w].standard_normal()
    for k0 in range(0, n1, BLOCK):
        k1 = min(k0 + BLOCK, n1)
        for w in range(w_n):
            g, rng, a, kick = drive_of[w], jit_rngs[w], ou_a[w], ou_kick[w]
            plane, rest = planes[g], rests[g]
            s0, s1, s2 = s[0, w], s[1, w], s[2, w]
            for k in range(k0, k1):
                e[k, w] = rest[k]
                p0, p1, p2 = plane[k, 0] + s0, plane[k, 1] + s1, plane[k, 2] + s2
                for j in range(3):
                    contact[k, j, w] = p0 * basis[0, j] + p1 * basis[1, j] + p2 * basis[2, j]
                if noisy:
                    s0 = a * s0 + kick * rng.standard_normal()
                    s1 = a * s1 + kick * rng.standard_normal()
                    s2 = a * s2 + kick * rng.standard_normal()
            s[0, w], s[1, w], s[2, w] = s0, s1, s2
            if noisy:
                drng, ds, cap = damp_rngs[w], damp_sigma[w], damp_cap[w]
                for k in range(k0, min(k1, n1 - 1)):
                    xi_rand[k, w] = min(math.exp(drng.standard_normal() * ds), cap)
