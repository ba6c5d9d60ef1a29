"""The batch's contact fill against the reference drive sampling, lane by lane: one drive
for every lane (the vectorised row) and lanes on two drives (the gathered rows)."""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.control.strategies import make_strategy
from kerchief.sim import SimParams
from kerchief.sim.drive import (
    DAMPING_SEED_TAG,
    JITTER_SEED_OFFSET,
    damping_sigma,
    ou_coefficients,
    plane_positions,
    sample_drive,
)
from kerchief.sim.kernel_soa import BLOCK, chunk_contact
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
