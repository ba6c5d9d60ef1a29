"""The batch's contact fill against the reference drive sampling, lane by lane: one drive
for every lane (the vectorised row) and lanes on two drives (the gathered rows); the
kernel that fills block by block against the whole fill."""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.control.strategies import make_strategy
from kerchief.sim import SimParams
from kerchief.sim.batch import FUSED_LANES
from kerchief.sim.chunks import CONTRACT
from kerchief.sim.drive import (
    DAMPING_SEED_TAG,
    JITTER_SEED_OFFSET,
    damping_sigma,
    ou_coefficients,
    plane_positions,
    sample_drive,
)
from kerchief.sim.kernel_fused import fused_kernels
from kerchief.sim.kernel_soa import (
    BLOCK,
    L_C,
    L_KC,
    L_KS,
    L_MASS,
    N_LANE,
    chunk_contact,
    jitter_start,
)
from kerchief.sim.pcg64 import seed_states


@pytest.mark.parametrize("two_drives", [False, True])
def test_the_fill_is_the_reference_drive_sampling_of_every_lane(two_drives):
    w, n = 16, 3 * BLOCK + 5  # a short last block
    lanes = [SimParams(noise=True, contact_jitter_m=0.002 * (1 + b % 3),
                       contact_jitter_tau_s=0.05 + 0.01 * b) for b in range(w)]  # fmt: skip
    drives = [make_strategy("accel"), make_strategy("throw")]
    drive_of = (np.arange(w) % 2) if two_drives else np.zeros(w, np.int64)
    h = lanes[0].substep_s
    planes = np.stack([plane_positions(d, h * np.arange(n + 1)) for d in drives])
    rests = np.stack([sample_drive(lanes[0], d, 0.0, n, noise=False).rest_radius_m
                      for d in drives])  # fmt: skip
    coef = np.array([[p.contact_jitter_m, *ou_coefficients(h, p.contact_jitter_m,
                      p.contact_jitter_tau_s), damping_sigma(p, h)[0]] for p in lanes]).T  # fmt: skip
    seeds = np.arange(w) * 13 + 2
    contact, e = np.empty((n + 1, 3, w)), np.empty((n + 1, w))
    log_xi = np.empty((n, w))
    chunk_contact(planes, rests, drive_of, lanes[0].basis, True,
                  seed_states(seeds, JITTER_SEED_OFFSET), seed_states(seeds, tag=DAMPING_SEED_TAG),
                  *coef, contact, e, log_xi)  # fmt: skip
    for b, p in enumerate(lanes):
        ref = sample_drive(p, drives[drive_of[b]], 0.0, n, seed=int(seeds[b]), noise=True)
        np.testing.assert_array_equal(e[:, b], ref.rest_radius_m)
        cap = damping_sigma(p, h)[1]
        np.testing.assert_array_equal(np.minimum(np.exp(log_xi[:, b]), cap), ref.xi_rand)
        # the reference's matrix product may round differently by an ulp
        np.testing.assert_allclose(contact[:, :, b], ref.contact_m, rtol=0, atol=1e-15)
    assert np.abs(contact[:, :, 0] - contact[:, :, 1]).max() > 1e-4  # the lanes differ


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_kernel_filling_by_blocks_equals_the_whole_fill_bit_for_bit(dtype):
    """fused_filled (fill and steps block by block) against chunk_contact's whole arrays
    run through fused_many: records at block edges and a short last block included."""
    p = SimParams(noise=True)
    si, sj, rest = p.springs
    w = FUSED_LANES[np.dtype(dtype)]
    _, many, filled = fused_kernels(si, sj, 8, w, False, CONTRACT[np.dtype(dtype)])
    n, h = 2 * BLOCK + 7, p.substep_s
    drives = [make_strategy("accel"), make_strategy("throw")]
    planes = np.stack([plane_positions(d, h * np.arange(n + 1)) for d in drives])
    rests = np.stack([sample_drive(p, d, 0.0, n, noise=False).rest_radius_m for d in drives])
    drive_of = np.arange(w) % 2
    a, kick = ou_coefficients(h, p.contact_jitter_m, p.contact_jitter_tau_s)
    sig, ak = np.full(w, p.contact_jitter_m), (np.full(w, a), np.full(w, kick))
    seeds = np.arange(w)
    x = (p.material_xy_m @ p.basis[:2])[:, :, None] + np.zeros((1, 1, w))
    lane = np.ones((N_LANE, w), dtype)
    lane[L_MASS], lane[L_KS], lane[L_KC], lane[L_C] = 0.01, 800.0, 10.0, 0.05
    xi = np.ones((1, n, w), dtype)
    rec = np.array([0, 5, BLOCK, BLOCK + 1, 2 * BLOCK, n], np.int64)
    args = (lane[None], p.gravity_vec_m_s2.astype(dtype), np.repeat(rest[None, :, None], w, 2)
            .astype(dtype), np.zeros((1, 8, 2, w), dtype), np.zeros((0, 8), dtype), dtype(h), rec,
            np.arange(rec.size))  # fmt: skip
    outs = []
    for kernel in ("many", "filled"):
        xc, vc = x[None].astype(dtype), np.zeros((1, 8, 3, w), dtype)
        out = np.zeros((2, 1, w, rec.size, 8, 3))
        jit = seed_states(seeds, JITTER_SEED_OFFSET)
        if kernel == "many":
            contact, e = np.empty((n + 1, 3, w), dtype), np.empty((n + 1, w), dtype)
            chunk_contact(planes, rests, drive_of, p.basis, True, jit, jit.copy(), sig, *ak,
                          sig, contact, e, np.empty((n, w)))  # fmt: skip
            many(xc, vc, contact[None], e[None], xi, False, *args, out[0], out[1], n)
        else:
            s0 = np.zeros((1, 3, w))
            jitter_start(jit, sig, s0[0])
            filled(xc, vc, planes, rests, drive_of[None], p.basis, True, jit[None], ak[0][None],
                   ak[1][None], s0, xi, *args, out[0], out[1])  # fmt: skip
        outs.append(out)
    np.testing.assert_array_equal(outs[0], outs[1])
    assert np.abs(outs[0][0, 0, :, -1] - outs[0][0, 0, :, 0]).max() > 1e-3  # it moved
