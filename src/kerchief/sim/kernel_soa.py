"""Structure-of-arrays batch support: the per-lane parameter rows, noise and contact filling.

Every state array ends in the rollout axis (x, v: (8, 3, W); contact: (n+1, 3, W)); the
sub-step itself is generated per spring topology in :mod:`kerchief.sim.kernel_fused` (the
physics and operation order of :func:`kerchief.sim.kernel_numba.integrate_one` without
collisions). Here: the rows of the per-lane parameter matrix, the compiled noise draws (the
NumPy reference's numbers, :mod:`kerchief.sim.pcg64`) and the contact fill in the chunked layout.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kerchief.sim.pcg64 import fill_normals

# rows of the per-lane parameter matrix (NL, W)
L_MASS, L_KS, L_KC, L_C, L_XI = range(5)
N_LANE = 5


BLOCK = 64  # sub-steps per block: a lane draws its normals for these, then all lanes advance


@nb.njit(cache=True, error_model="numpy")
def chunk_contact(planes, rests, drive_of, basis, noisy, jit_st, damp_st, sigma_m, ou_a,
                  ou_kick, damp_sigma, contact, e, log_xi):  # fmt: skip
    """One chunk's world contact positions ``contact`` (n+1, 3, W), tether rest radii ``e``
    (n+1, W) and, when ``noisy``, the logarithms of its damping factors ``log_xi`` (n, W,
    float64), filled in blocks of :data:`BLOCK` sub-steps; the caller takes their exp and
    cap with NumPy's own vectorised exp, the reference's (``drive.damping_noise``).

    Lane w rides drive ``drive_of[w]``: ``planes[.]`` (noise-free rotation-plane positions,
    (n+1, 3)) and ``rests[.]`` (the rest radius, (n+1,))
    plus, when noisy, the OU jitter of ``drive.ou_jitter``, s_0 = sigma_m N, s_{k+1} =
    a s_k + kick N, its normals drawn from PCG64 state ``jit_st[w]`` in the order of
    ``drive.ou_draws`` (s_0's three, then three a sample), and the damping of
    ``drive.damping_noise`` from ``damp_st[w]`` (:mod:`kerchief.sim.pcg64`, states advanced
    in place): the NumPy reference's numbers, with no array of normals in between.
    Per block, each lane draws its normals (its own stream, in order) into a small buffer;
    the recursion and the basis product then run with the lane index innermost, the layout
    of ``contact``.
    """
    n1 = contact.shape[0]
    w_n = contact.shape[2]
    s = np.zeros((3, w_n))
    nz = np.empty((BLOCK, 3, w_n))  # float64 whatever the chunk's dtype: the reference's
    nd = np.empty((BLOCK, w_n))
    buf = np.empty(3 * BLOCK)  # one lane's draws for a block, in its stream's order
    b00, b01, b02 = basis[0, 0], basis[0, 1], basis[0, 2]
    b10, b11, b12 = basis[1, 0], basis[1, 1], basis[1, 2]
    b20, b21, b22 = basis[2, 0], basis[2, 1], basis[2, 2]
    if noisy:
        for w in range(w_n):
            fill_normals(jit_st, w, buf[:3])
            for j in range(3):
                s[j, w] = sigma_m[w] * buf[j]
    for k0 in range(0, n1, BLOCK):
        k1 = min(k0 + BLOCK, n1)
        kd = min(k1, n1 - 1)  # n damping factors for n + 1 contact rows
        if noisy:
            for w in range(w_n):
                fill_normals(jit_st, w, buf[: 3 * (k1 - k0)])
                for k in range(k1 - k0):
                    nz[k, 0, w], nz[k, 1, w], nz[k, 2, w] = (
                        buf[3 * k],
                        buf[3 * k + 1],
                        buf[3 * k + 2],
                    )
                fill_normals(damp_st, w, buf[: kd - k0])
                for k in range(kd - k0):
                    nd[k, w] = buf[k]
        for k in range(k0, k1):
            for w in range(w_n):
                g = drive_of[w]
                e[k, w] = rests[g, k]
                p0 = planes[g, k, 0] + s[0, w]
                p1 = planes[g, k, 1] + s[1, w]
                p2 = planes[g, k, 2] + s[2, w]
                contact[k, 0, w] = p0 * b00 + p1 * b10 + p2 * b20
                contact[k, 1, w] = p0 * b01 + p1 * b11 + p2 * b21
                contact[k, 2, w] = p0 * b02 + p1 * b12 + p2 * b22
            if noisy:
                for j in range(3):
                    for w in range(w_n):
                        s[j, w] = ou_a[w] * s[j, w] + ou_kick[w] * nz[k - k0, j, w]
                if k < kd:
                    for w in range(w_n):
                        log_xi[k, w] = nd[k - k0, w] * damp_sigma[w]
