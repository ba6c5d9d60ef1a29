"""Structure-of-arrays Numba kernel: W rollouts side by side, the innermost loop over rollouts.

Every state array ends in the rollout axis (x, v: (8, 3, W); contact: (n+1, 3, W)), so each
sub-step is a sequence of short, branch-free loops over W independent lanes that LLVM turns
into SIMD code. The physics and the order of every floating-point operation are those of
:func:`kerchief.sim.kernel_numba.integrate_one` without collisions (gravity + springs +
tethers -> v += h f / m -> v *= xi xi_rand -> x += h v), so results equal the NumPy
reference to rounding (divisions are taken once per spring as a reciprocal, and h / m once per
lane: a few ulp per step, far inside the 1e-9 m tested). The same code runs float32 lanes
when every array and ``h`` are float32 (``precision="float32"`` in :mod:`kerchief.sim.batch`;
its error against float64 is bounded in tests/sim/test_sim_precision.py). Per-lane parameters (mass, k_s, k_c, c, xi, rest lengths, material
layout) let one call run different parameter sets; ``held`` keeps the contact at row 0 (the
drape settling).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# rows of the per-lane parameter matrix (NL, W)
L_MASS, L_KS, L_KC, L_C, L_XI = range(5)
N_LANE = 5


@nb.njit(cache=True, fastmath=False, boundscheck=False, error_model="numpy")
def soa_steps(x, v, contact, e, xi_rand, held, lane, grav, si, sj, rest, mat, h, rec_idx,
              out_x, out_v):  # fmt: skip
    """Advance W lanes in place by ``xi_rand.shape[0]`` sub-steps, recording states.

    x, v: (8, 3, W); contact: (n+1, 3, W) world positions (row 0 only when ``held``);
    e: (n+1, W) tether rest radius (row 0 when held); xi_rand: (n, W); lane: (N_LANE, W); rest: (S, W); mat: (8, 2, W); rec_idx: sorted sub-step
    indices in [0, n]; out_x / out_v: (len(rec_idx), 8, 3, W).
    """
    n = xi_rand.shape[0]
    npart = x.shape[0]
    w_n = x.shape[2]
    ns = si.shape[0]
    dt = x.dtype  # float64, or float32 lanes (twice as many per vector): one precision
    one = np.ones(1, dt)[0]
    f = np.empty((npart, 3, w_n), dt)
    dv = np.empty((3, w_n), dt)
    hm = np.empty(w_n, dt)
    ks = lane[L_KS]
    kc = lane[L_KC]
    c = lane[L_C]
    xi = lane[L_XI]
    mg = np.empty((3, w_n), dt)
    for w in range(w_n):
        hm[w] = h / lane[L_MASS, w]
        for j in range(3):
            mg[j, w] = lane[L_MASS, w] * grav[j]
    inv_h = one / h
    nrec = rec_idx.shape[0]
    r = 0
    for k in range(n + 1):
        while r < nrec and rec_idx[r] == k:
            out_x[r] = x
            out_v[r] = v
            r += 1
        if k == n:
            break
        k0 = 0 if held else k
        k1 = 0 if held else k + 1
        d0, d1, ek, xr = contact[k0], contact[k1], e[k0], xi_rand[k]
        for i in range(npart):
            fi = f[i]
            for j in range(3):
                for w in range(w_n):
                    fi[j, w] = mg[j, w]
        for s in range(ns):
            a, b = si[s], sj[s]
            xa, xb, va, vb = x[a], x[b], v[a], v[b]
            fa, fb = f[a], f[b]
            rs = rest[s]
            for w in range(w_n):
                dx0 = xb[0, w] - xa[0, w]
                dx1 = xb[1, w] - xa[1, w]
                dx2 = xb[2, w] - xa[2, w]
                ln = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
                inv = one / ln
                u0, u1, u2 = dx0 * inv, dx1 * inv, dx2 * inv
                kk = ks[w] if ln > rs[w] else kc[w]
                rv = (
                    (vb[0, w] - va[0, w]) * u0
                    + (vb[1, w] - va[1, w]) * u1
                    + (vb[2, w] - va[2, w]) * u2
                )
                fs = kk * (ln - rs[w]) + c[w] * rv
                fa[0, w] += fs * u0
                fa[1, w] += fs * u1
                fa[2, w] += fs * u2
                fb[0, w] -= fs * u0
                fb[1, w] -= fs * u1
                fb[2, w] -= fs * u2
        for j in range(3):  # the contact's velocity: forward difference over the sub-step
            for w in range(w_n):
                dv[j, w] = (d1[j, w] - d0[j, w]) * inv_h
        for i in range(npart):
            xi_, vi, fi, mi = x[i], v[i], f[i], mat[i]
            for w in range(w_n):
                dx0 = d0[0, w] - xi_[0, w]
                dx1 = d0[1, w] - xi_[1, w]
                dx2 = d0[2, w] - xi_[2, w]
                ln = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
                ex = ek[w] - mi[0, w]
                rl = math.sqrt(ex * ex + mi[1, w] * mi[1, w])
                inv = one / ln
                u0, u1, u2 = dx0 * inv, dx1 * inv, dx2 * inv
                kk = ks[w] if ln > rl else kc[w]
                rv = (
                    (dv[0, w] - vi[0, w]) * u0
                    + (dv[1, w] - vi[1, w]) * u1
                    + (dv[2, w] - vi[2, w]) * u2
                )
                fs = kk * (ln - rl) + c[w] * rv
                fi[0, w] += fs * u0
                fi[1, w] += fs * u1
                fi[2, w] += fs * u2
        for i in range(npart):
            xi_, vi, fi = x[i], v[i], f[i]
            for j in range(3):
                for w in range(w_n):
                    vij = (vi[j, w] + hm[w] * fi[j, w]) * (xi[w] * xr[w])
                    vi[j, w] = vij
                    xi_[j, w] += h * vij


@nb.njit(cache=True, parallel=True, error_model="numpy")
def soa_many(x, v, contact, e, xi_rand, held, lane, grav, si, sj, rest, mat, h, rec_idx,
             out_x, out_v):  # fmt: skip
    """C chunks of W lanes in parallel: every array above with a leading chunk axis."""
    for ci in nb.prange(x.shape[0]):
        soa_steps(x[ci], v[ci], contact[ci], e[ci], xi_rand[ci], held, lane[ci], grav, si, sj,
                  rest[ci], mat[ci], h, rec_idx, out_x[ci], out_v[ci])  # fmt: skip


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
