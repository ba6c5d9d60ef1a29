"""Numba kernels: one rollout (``integrate_one``), many in parallel (``integrate_many``), an
ensemble on one drive serially (``integrate_members``).

All run the very same compiled sub-step as :mod:`kerchief.sim.kernel_numpy` (the
reference): forces (gravity, springs, tethers) -> v += h a -> impulse collisions (Jacobi:
every impulse from the same pre-collision velocities) -> v *= xi xi_rand -> x += h v.
Only arrays and scalars cross this boundary; ``prm`` is packed by :func:`pack_params`.
Every kernel releases the GIL (``nogil``): the measuring stage steps the ensemble in a thread
of its own, beside the threads decoding and measuring frames.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# Indices into the packed parameter vector.
P_MASS, P_KS, P_KC, P_C, P_GX, P_GY, P_GZ, P_XI, P_COLL, P_EPS, P_ETA, P_TETHER = range(12)
N_PRM = 12


@nb.njit(cache=True, nogil=True, fastmath=False)
def _collide(x, v, dv, dk, dk1, h, m, eps, eta, pp, pa, pb, wcontact_vel):
    """Add collision velocity corrections of every (particle, triangle) pair to ``dv``."""
    dv[:, :] = 0.0
    npair = pp.shape[0]
    for q in range(npair):
        p, a, b = pp[q], pa[q], pb[q]
        ax, ay, az = dk[0], dk[1], dk[2]
        e1x, e1y, e1z = x[a, 0] - ax, x[a, 1] - ay, x[a, 2] - az
        e2x, e2y, e2z = x[b, 0] - ax, x[b, 1] - ay, x[b, 2] - az
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn < 1e-12:
            continue
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        s0 = (x[p, 0] - ax) * nx + (x[p, 1] - ay) * ny + (x[p, 2] - az) * nz
        s1 = (
            (x[p, 0] + h * v[p, 0] - dk1[0]) * nx
            + (x[p, 1] + h * v[p, 1] - dk1[1]) * ny
            + (x[p, 2] + h * v[p, 2] - dk1[2]) * nz
        )
        if s0 * s1 >= 0.0:
            continue
        tau = s0 / (s0 - s1)
        # crossing point and triangle, both moved by tau of the step
        qx = x[p, 0] + tau * h * v[p, 0]
        qy = x[p, 1] + tau * h * v[p, 1]
        qz = x[p, 2] + tau * h * v[p, 2]
        cax = dk[0] + tau * (dk1[0] - dk[0])
        cay = dk[1] + tau * (dk1[1] - dk[1])
        caz = dk[2] + tau * (dk1[2] - dk[2])
        ubx = x[a, 0] + tau * h * v[a, 0] - cax
        uby = x[a, 1] + tau * h * v[a, 1] - cay
        ubz = x[a, 2] + tau * h * v[a, 2] - caz
        ucx = x[b, 0] + tau * h * v[b, 0] - cax
        ucy = x[b, 1] + tau * h * v[b, 1] - cay
        ucz = x[b, 2] + tau * h * v[b, 2] - caz
        wx, wy, wz = qx - cax, qy - cay, qz - caz
        d11 = ubx * ubx + uby * uby + ubz * ubz
        d12 = ubx * ucx + uby * ucy + ubz * ucz
        d22 = ucx * ucx + ucy * ucy + ucz * ucz
        d1w = ubx * wx + uby * wy + ubz * wz
        d2w = ucx * wx + ucy * wy + ucz * wz
        den = d11 * d22 - d12 * d12
        if den < 1e-18:
            continue
        wb = (d22 * d1w - d12 * d2w) / den
        wc = (d11 * d2w - d12 * d1w) / den
        wa = 1.0 - wb - wc
        if wa < 0.0 or wb < 0.0 or wc < 0.0:
            continue
        vtx = wa * wcontact_vel[0] + wb * v[a, 0] + wc * v[b, 0]
        vty = wa * wcontact_vel[1] + wb * v[a, 1] + wc * v[b, 1]
        vtz = wa * wcontact_vel[2] + wb * v[a, 2] + wc * v[b, 2]
        rx, ry, rz = v[p, 0] - vtx, v[p, 1] - vty, v[p, 2] - vtz
        vn = rx * nx + ry * ny + rz * nz
        if vn * s0 >= 0.0:  # not approaching the plane: the triangle swept through it
            continue
        tx, ty, tz = rx - vn * nx, ry - vn * ny, rz - vn * nz
        inv = (1.0 + wb * wb + wc * wc) / m  # the contact is kinematic (infinite mass)
        jx = (-(1.0 + eps) * vn * nx - eta * tx) / inv
        jy = (-(1.0 + eps) * vn * ny - eta * ty) / inv
        jz = (-(1.0 + eps) * vn * nz - eta * tz) / inv
        dv[p, 0] += jx / m
        dv[p, 1] += jy / m
        dv[p, 2] += jz / m
        dv[a, 0] -= wb * jx / m
        dv[a, 1] -= wb * jy / m
        dv[a, 2] -= wb * jz / m
        dv[b, 0] -= wc * jx / m
        dv[b, 1] -= wc * jy / m
        dv[b, 2] -= wc * jz / m


@nb.njit(cache=True, nogil=True, fastmath=False)
def integrate_one(x, v, d, e, xi_rand, prm, si, sj, rest, mat, pp, pa, pb, rec_idx, out_x, out_v):
    """Integrate one rollout in place over ``xi_rand.shape[0]`` sub-steps, recording states.

    x, v: (8, 3); d: (n+1, 3) contact; e: (n+1,) tether rest radius; rec_idx: sorted sub-step
    indices in [0, n] at which (x, v) go to out_x / out_v (len(rec_idx), 8, 3).
    """
    n = xi_rand.shape[0]
    npart = x.shape[0]
    m = prm[P_MASS]
    ks, kc, c = prm[P_KS], prm[P_KC], prm[P_C]
    f = np.empty((npart, 3))
    dv = np.zeros((npart, 3))
    dvel = np.empty(3)
    nrec = rec_idx.shape[0]
    r = 0
    h = prm[N_PRM]  # the sub-step rides at the end of prm
    for k in range(n + 1):
        while r < nrec and rec_idx[r] == k:
            out_x[r, :, :] = x
            out_v[r, :, :] = v
            r += 1
        if k == n:
            break
        for i in range(npart):
            f[i, 0] = m * prm[P_GX]
            f[i, 1] = m * prm[P_GY]
            f[i, 2] = m * prm[P_GZ]
        for s in range(si.shape[0]):
            a, b = si[s], sj[s]
            dx0 = x[b, 0] - x[a, 0]
            dx1 = x[b, 1] - x[a, 1]
            dx2 = x[b, 2] - x[a, 2]
            ln = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
            u0, u1, u2 = dx0 / ln, dx1 / ln, dx2 / ln
            kk = ks if ln > rest[s] else kc
            rv = (v[b, 0] - v[a, 0]) * u0 + (v[b, 1] - v[a, 1]) * u1 + (v[b, 2] - v[a, 2]) * u2
            fs = kk * (ln - rest[s]) + c * rv
            f[a, 0] += fs * u0
            f[a, 1] += fs * u1
            f[a, 2] += fs * u2
            f[b, 0] -= fs * u0
            f[b, 1] -= fs * u1
            f[b, 2] -= fs * u2
        for j in range(3):
            dvel[j] = (d[k + 1, j] - d[k, j]) / h
        if prm[P_TETHER] != 0.0:
            for i in range(npart):
                dx0 = d[k, 0] - x[i, 0]
                dx1 = d[k, 1] - x[i, 1]
                dx2 = d[k, 2] - x[i, 2]
                ln = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
                ex = e[k] - mat[i, 0]
                rl = math.sqrt(ex * ex + mat[i, 1] * mat[i, 1])
                u0, u1, u2 = dx0 / ln, dx1 / ln, dx2 / ln
                kk = ks if ln > rl else kc
                rv = (dvel[0] - v[i, 0]) * u0 + (dvel[1] - v[i, 1]) * u1 + (dvel[2] - v[i, 2]) * u2
                fs = kk * (ln - rl) + c * rv
                f[i, 0] += fs * u0
                f[i, 1] += fs * u1
                f[i, 2] += fs * u2
        for i in range(npart):
            for j in range(3):
                v[i, j] += h * f[i, j] / m
        if prm[P_COLL] != 0.0:
            _collide(x, v, dv, d[k], d[k + 1], h, m, prm[P_EPS], prm[P_ETA], pp, pa, pb, dvel)
            for i in range(npart):
                for j in range(3):
                    v[i, j] += dv[i, j]
        damp = prm[P_XI] * xi_rand[k]
        for i in range(npart):
            for j in range(3):
                v[i, j] *= damp
                x[i, j] += h * v[i, j]


@nb.njit(cache=True, nogil=True, parallel=True)
def integrate_many(
    x, v, d, e, xi_rand, drive_of, prm, si, sj, rest, mat, pp, pa, pb, rec_idx, out_x, out_v
):
    """Batched rollouts: x, v (B, 8, 3); drives (D, ...) picked per rollout by ``drive_of``."""
    for b in nb.prange(x.shape[0]):
        g = drive_of[b]
        integrate_one(
            x[b], v[b], d[g], e[g], xi_rand[g], prm, si, sj, rest, mat, pp, pa, pb, rec_idx,
            out_x[b], out_v[b],
        )  # fmt: skip


@nb.njit(cache=True, nogil=True)
def integrate_members(xs, vs, d, e, xi_rand, prm, si, sj, rest, mat, pp, pa, pb, rec_idx,
                      out_x, out_v):  # fmt: skip
    """``integrate_one`` for each member b of (xs[b], vs[b]) on one drive, serially: one
    call for the ensemble instead of one each (``integrate_many`` fans lanes out over
    threads, for a few dozen sub-steps a frame not worth the threads' wake-up)."""
    for b in range(xs.shape[0]):
        integrate_one(xs[b], vs[b], d, e, xi_rand, prm, si, sj, rest, mat, pp, pa, pb,
                      rec_idx, out_x[b], out_v[b])  # fmt: skip


def pack_params(params, substep_s: float | None = None, *, tethers: bool = True) -> np.ndarray:
    """Pack a :class:`SimParams` into the float vector the kernels read (sub-step last)."""
    h = params.substep_s if substep_s is None else substep_s
    g = params.gravity_vec_m_s2
    prm = np.zeros(N_PRM + 1)
    prm[P_MASS] = params.particle_mass_kg
    prm[P_KS] = params.k_tension_n_m
    prm[P_KC] = params.k_compression_n_m
    prm[P_C] = params.spring_damping_n_s_m
    prm[P_GX], prm[P_GY], prm[P_GZ] = g
    prm[P_XI] = params.velocity_factor(h)
    prm[P_COLL] = 1.0 if params.collisions else 0.0
    prm[P_EPS] = params.restitution
    prm[P_ETA] = params.momentum_loss
    prm[P_TETHER] = 1.0 if tethers else 0.0
    prm[N_PRM] = h
    return prm


def collision_pairs(params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(particle, triangle vertex a, triangle vertex b) for every triangle not holding the particle."""
    tri = params.triangles
    pp, pa, pb = [], [], []
    for p in range(params.material_xy_m.shape[0]):
        for _, a, b in tri:
            if p not in (a, b):
                pp.append(p)
                pa.append(a)
                pb.append(b)
    return (np.array(pp, np.int64), np.array(pa, np.int64), np.array(pb, np.int64))


@nb.njit(cache=True, nogil=True)
def ou_recursion(state0, noise, a, kick):
    """out[k] = state_k with state_{k+1} = a state_k + kick noise[k] (an OU process sampled)."""
    out = np.empty_like(noise)
    s0, s1, s2 = state0[0], state0[1], state0[2]
    for k in range(noise.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = s0, s1, s2
        s0 = a * s0 + kick * noise[k, 0]
        s1 = a * s1 + kick * noise[k, 1]
        s2 = a * s2 + kick * noise[k, 2]
    return out
