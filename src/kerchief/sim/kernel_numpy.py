"""The plain NumPy reference: one sub-step = whole-array passes, written for clarity.

Same signature and same physics as :func:`kerchief.sim.kernel_numba.integrate_one`; the
fast paths are tested against this one.
"""

from __future__ import annotations

import numpy as np

from kerchief.sim.kernel_numba import (
    N_PRM,
    P_C,
    P_COLL,
    P_EPS,
    P_ETA,
    P_GX,
    P_GZ,
    P_KC,
    P_KS,
    P_MASS,
    P_TETHER,
    P_XI,
)


def _axial_force(dx, dv, rest, ks, kc, c):
    """Scalar axial force k (l - L) + c (dv . u) and unit vector u for spring vectors dx."""
    ln = np.linalg.norm(dx, axis=-1)
    u = dx / ln[..., None]
    k = np.where(ln > rest, ks, kc)
    return k * (ln - rest) + c * np.sum(dv * u, axis=-1), u


def collision_dv(x, v, dk, dk1, vel_contact, h, m, eps, eta, pp, pa, pb):
    """Velocity corrections (8, 3) from every (particle, triangle) pair crossing this step.

    Triangles are (contact, a, b); the contact is kinematic. Impulse J makes the relative
    normal velocity -eps v_n and removes eta of the tangential one; it acts on the particle
    and, weighted by barycentric weights, on the triangle's two particle vertices.
    """
    xp, xa, xb = x[pp], x[pa], x[pb]
    n = np.cross(xa - dk, xb - dk)
    nn = np.linalg.norm(n, axis=1)
    ok = nn >= 1e-12
    n = n / np.where(ok, nn, 1.0)[:, None]
    s0 = np.sum((xp - dk) * n, axis=1)
    s1 = np.sum((xp + h * v[pp] - dk1) * n, axis=1)
    ok &= s0 * s1 < 0.0
    tau = np.where(ok, s0 / np.where(ok, s0 - s1, 1.0), 0.0)[:, None]
    q = xp + tau * h * v[pp]
    ca = dk + tau * (dk1 - dk)
    ub = xa + tau * h * v[pa] - ca
    uc = xb + tau * h * v[pb] - ca
    w = q - ca
    d11, d12, d22 = (ub * ub).sum(1), (ub * uc).sum(1), (uc * uc).sum(1)
    d1w, d2w = (ub * w).sum(1), (uc * w).sum(1)
    den = d11 * d22 - d12 * d12
    ok &= den >= 1e-18
    den = np.where(ok, den, 1.0)
    wb = (d22 * d1w - d12 * d2w) / den
    wc = (d11 * d2w - d12 * d1w) / den
    wa = 1.0 - wb - wc
    ok &= (wa >= 0) & (wb >= 0) & (wc >= 0)
    vt = wa[:, None] * vel_contact + wb[:, None] * v[pa] + wc[:, None] * v[pb]
    rel = v[pp] - vt
    vn = np.sum(rel * n, axis=1)
    ok &= vn * s0 < 0.0
    tang = rel - vn[:, None] * n
    inv = (1.0 + wb * wb + wc * wc) / m
    j = (-(1.0 + eps) * vn[:, None] * n - eta * tang) / inv[:, None]
    j[~ok] = 0.0
    dv = np.zeros_like(v)
    np.add.at(dv, pp, j / m)
    np.add.at(dv, pa, -wb[:, None] * j / m)
    np.add.at(dv, pb, -wc[:, None] * j / m)
    return dv


def integrate_one_numpy(
    x, v, d, e, xi_rand, prm, si, sj, rest, mat, pp, pa, pb, rec_idx, out_x, out_v
):
    """Reference integrator; mutates x, v and fills out_x / out_v like the Numba kernel."""
    n = xi_rand.shape[0]
    m, ks, kc, c, h = prm[P_MASS], prm[P_KS], prm[P_KC], prm[P_C], prm[N_PRM]
    gravity_force = m * prm[P_GX : P_GZ + 1]
    rec_pos = {}
    for r, k in enumerate(rec_idx):
        rec_pos.setdefault(int(k), []).append(r)
    for k in range(n + 1):
        for r in rec_pos.get(k, ()):
            out_x[r] = x
            out_v[r] = v
        if k == n:
            break
        f = np.broadcast_to(gravity_force, x.shape).copy()
        fs, u = _axial_force(x[sj] - x[si], v[sj] - v[si], rest, ks, kc, c)
        np.add.at(f, si, fs[:, None] * u)
        np.add.at(f, sj, -fs[:, None] * u)
        vel_contact = (d[k + 1] - d[k]) / h
        if prm[P_TETHER] != 0.0:
            tether_rest = np.hypot(e[k] - mat[:, 0], mat[:, 1])
            ft, ut = _axial_force(d[k] - x, vel_contact - v, tether_rest, ks, kc, c)
            f += ft[:, None] * ut
        v += h * f / m
        if prm[P_COLL] != 0.0:
            v += collision_dv(
                x, v, d[k], d[k + 1], vel_contact, h, m, prm[P_EPS], prm[P_ETA], pp, pa, pb
            )
        v *= prm[P_XI] * xi_rand[k]
        x += h * v
