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
def lane_contact(plane, basis, noisy, jit_rng, damp_rng, sigma_m, ou_a, ou_kick, damp_sigma,
                 damp_cap, contact, xi_rand):  # fmt: skip
    """One lane's world contact positions ``contact`` (n+1, 3) and, when ``noisy``, its
    damping factors ``xi_rand`` (n,), written where they lie (views into the chunked arrays).

    plane: (n+1, 3) the drive's noise-free rotation-plane positions. Noisy: the OU jitter of
    ``drive.ou_jitter`` added, s_0 = sigma_m N, s_{k+1} = a s_k + kick N, its normals drawn
    from ``jit_rng`` in the order of ``drive.ou_draws`` (s_0's three, then three a sample)
    and the damping of ``drive.damping_noise`` from ``damp_rng``: the NumPy reference's
    numbers, with no (n+1, 3) array of normals in between.
    """
    s0 = s1 = s2 = 0.0
    if noisy:
        s0 = sigma_m * jit_rng.standard_normal()
        s1 = sigma_m * jit_rng.standard_normal()
        s2 = sigma_m * jit_rng.standard_normal()
    for k in range(plane.shape[0]):
        p0, p1, p2 = plane[k, 0] + s0, plane[k, 1] + s1, plane[k, 2] + s2
        for j in range(3):
            contact[k, j] = p0 * basis[0, j] + p1 * basis[1, j] + p2 * basis[2, j]
        if noisy:
            s0 = ou_a * s0 + ou_kick * jit_rng.standard_normal()
            s1 = ou_a * s1 + ou_kick * jit_rng.standard_normal()
            s2 = ou_a * s2 + ou_kick * jit_rng.standard_normal()
    if noisy:
        for k in range(xi_rand.shape[0]):
            xi_rand[k] = min(math.exp(damp_rng.standard_normal() * damp_sigma), damp_cap)
