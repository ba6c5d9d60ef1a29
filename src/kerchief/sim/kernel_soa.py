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

from kerchief.sim.pcg64 import fill_normals, fill_normals_lanes

# rows of the per-lane parameter matrix (NL, W)
L_MASS, L_KS, L_KC, L_C, L_XI = range(5)
N_LANE = 5


BLOCK = 64  # sub-steps per block: a lane draws its normals for these, then all lanes advance


@nb.njit(cache=True, error_model="numpy")
def chunk_contact(planes, rests, drive_of, basis, noisy, jit_st, damp_st, sigma_m, ou_a,
                  ou_kick, damp_sigma, contact, e, log_xi):  # fmt: skip
    """One chunk's world contact positions ``contact`` (n+1, 3, W), tether rest radii ``e``
    (n+1, W) and, when ``noisy``, the logarithms of its damping factors ``log_xi`` (n, W,
    float64), whole; the caller takes their exp and cap with NumPy's own vectorised exp, the
    reference's (``drive.damping_noise``). The batch kernel runs the same pieces block by
    block (:func:`fill_rows`), its contact rows never leaving the cache.

    Lane w rides drive ``drive_of[w]``: ``planes[.]`` (noise-free rotation-plane positions,
    (n+1, 3)) and ``rests[.]`` (the rest radius, (n+1,))
    plus, when noisy, the OU jitter of ``drive.ou_jitter``, s_0 = sigma_m N, s_{k+1} =
    a s_k + kick N, its normals drawn from PCG64 state ``jit_st[w]`` in the order of
    ``drive.ou_draws`` (s_0's three, then three a sample), and the damping of
    ``drive.damping_noise`` from ``damp_st[w]`` (:mod:`kerchief.sim.pcg64`, states advanced
    in place): the NumPy reference's numbers, with no array of normals in between.
    """
    n1, w_n = contact.shape[0], contact.shape[2]
    s = np.zeros((3, w_n))
    sj = np.zeros((BLOCK, 3, w_n))
    buf = np.empty((3 * BLOCK, w_n))
    if noisy:
        jitter_start(jit_st, sigma_m, s)
        damping_logs(damp_st, damp_sigma, log_xi)
    for k0 in range(0, n1, BLOCK):
        k1 = min(k0 + BLOCK, n1)
        fill_rows(planes, rests, drive_of, basis, noisy, jit_st, ou_a, ou_kick, s, k0,
                  contact[k0:k1], e[k0:k1], sj, buf)  # fmt: skip


@nb.njit(cache=True, error_model="numpy")
def jitter_start(jit_st, sigma_m, s):
    """Each lane's OU jitter at sub-step 0, s_0 = sigma_m N, into ``s`` (3, W)."""
    buf = np.empty(3)
    for w in range(s.shape[1]):
        fill_normals(jit_st, w, buf)
        for j in range(3):
            s[j, w] = sigma_m[w] * buf[j]


@nb.njit(cache=True, error_model="numpy")
def damping_logs(damp_st, damp_sigma, log_xi):
    """The logarithms of every lane's damping factors, sigma N, into ``log_xi`` (n, W)."""
    n, w_n = log_xi.shape
    buf = np.empty((BLOCK, w_n))
    for k0 in range(0, n, BLOCK):
        m = min(BLOCK, n - k0)
        fill_normals_lanes(damp_st, buf[:m])
        for k in range(m):
            for w in range(w_n):
                log_xi[k0 + k, w] = buf[k, w] * damp_sigma[w]


@nb.njit(cache=True, error_model="numpy")
def fill_rows(planes, rests, drive_of, basis, noisy, jit_st, ou_a, ou_kick, s, k_lo, contact,
              e, sj, buf):  # fmt: skip
    """Contact rows ``contact`` (m, 3, W) and rest radii ``e`` (m, W) of sub-steps k_lo ..
    k_lo + m - 1 (m <= :data:`BLOCK`), the jitter ``s`` (3, W) carried from k_lo to
    k_lo + m. Each lane draws its block of normals (its own stream, in order) into its
    column of ``buf`` (3 m, W), two lanes interleaved; the OU recursion, the jitter kept per
    sub-step in ``sj``, and the basis product run with the lane index innermost, the layout
    of ``contact``, the drive's row read once when every lane rides one drive."""
    m, w_n = contact.shape[0], contact.shape[2]
    b00, b01, b02 = basis[0, 0], basis[0, 1], basis[0, 2]
    b10, b11, b12 = basis[1, 0], basis[1, 1], basis[1, 2]
    b20, b21, b22 = basis[2, 0], basis[2, 1], basis[2, 2]
    g0 = drive_of[0]
    one_drive = True
    for w in range(w_n):
        one_drive &= drive_of[w] == g0
    if noisy:
        fill_normals_lanes(jit_st, buf[: 3 * m])
        for k in range(m):
            for j in range(3):  # rows as 1-d views: few enough pointers for LLVM to vectorise
                sr, sk, nk = s[j], sj[k, j], buf[3 * k + j]
                for w in range(w_n):
                    sk[w] = sr[w]
                    sr[w] = ou_a[w] * sr[w] + ou_kick[w] * nk[w]
    else:
        sj[:] = 0.0
    for i in range(m):
        k = k_lo + i
        s0, s1, s2, er = sj[i, 0], sj[i, 1], sj[i, 2], e[i]
        if one_drive:  # the drive's row once for all lanes; one output row per lane loop,
            # so LLVM vectorises it (few enough pointers for its run-time alias checks)
            er[:] = rests[g0, k]
            q0, q1, q2 = planes[g0, k, 0], planes[g0, k, 1], planes[g0, k, 2]
            for j in range(3):
                cj, ba, bb, bc = contact[i, j], basis[0, j], basis[1, j], basis[2, j]
                for w in range(w_n):
                    cj[w] = (q0 + s0[w]) * ba + (q1 + s1[w]) * bb + (q2 + s2[w]) * bc
        else:
            for w in range(w_n):
                g = drive_of[w]
                er[w] = rests[g, k]
                p0 = planes[g, k, 0] + s0[w]
                p1 = planes[g, k, 1] + s1[w]
                p2 = planes[g, k, 2] + s2[w]
                contact[i, 0, w] = p0 * b00 + p1 * b10 + p2 * b20
                contact[i, 1, w] = p0 * b01 + p1 * b11 + p2 * b21
                contact[i, 2, w] = p0 * b02 + p1 * b12 + p2 * b22
