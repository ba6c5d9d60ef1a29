"""float32 lanes of the SoA batch: an option whose error against float64 is bounded here,
and the generated kernel's machine code is packed vector arithmetic in both precisions."""

from __future__ import annotations

import re

import numba
import numpy as np
import pytest

from kerchief.control.strategies import make_strategy
from kerchief.errors import ConfigError
from kerchief.sim import SimParams
from kerchief.sim import kernel_soa as ks
from kerchief.sim.batch import FUSED_LANES, rollout_batch, rollout_lanes
from kerchief.sim.kernel_fused import fused_kernels
from machine_code import needs_avx


def test_float32_stays_within_its_bound_of_float64_without_noise():
    # measured: 3e-3 at most (the spin-up at 4 s), 8e-6 on the final unfolding (16 seeds,
    # 10 s); with noise, single rollouts part during the spin-up (up to 0.4), which is
    # why the fit keeps float64
    p, drive = SimParams(), make_strategy("accel")
    a = rollout_batch(p, drive, 6.0, range(4))
    b = rollout_batch(p, drive, 6.0, range(4), precision="float32")
    err = np.abs(a.unfolding - b.unfolding)
    assert err.max() < 1e-2
    assert 0 < np.abs(a.final_unfolding() - b.final_unfolding()).max() < 1e-3
    # float32 really ran: its error is far above float64's rounding
    assert err.max() > 1e-7


def test_an_unknown_precision_is_refused():
    with pytest.raises(ConfigError, match="precision"):
        rollout_lanes([SimParams()], [make_strategy("accel")], [0], 10, np.arange(3),
                      precision="float16")  # fmt: skip


@needs_avx
@pytest.mark.parametrize("dtype, suffix, shared_rest, contract",
                         [(np.float64, "pd", False, False), (np.float32, "ps", False, False),
                          (np.float64, "pd", True, False), (np.float32, "ps", True, True)])  # fmt: skip
def test_the_generated_kernel_is_packed_vector_code(dtype, suffix, shared_rest, contract):
    p = SimParams()
    si, sj, rest = p.springs
    w = FUSED_LANES[np.dtype(dtype)]
    fused = fused_kernels(si, sj, 8, w, shared_rest, contract)[0]
    fm = {"contract"} if contract else False  # uncached, to read its machine code
    steps = numba.njit(error_model="numpy", boundscheck=False, fastmath=fm)(fused.py_func)
    n = 4
    z = lambda *s: np.zeros((*s, w), dtype)  # noqa: E731
    lane = np.ones((ks.N_LANE, w), dtype)
    x = np.random.default_rng(0).normal(size=(8, 3, w)).astype(dtype)
    steps(x, z(8, 3), z(n + 1, 3), z(n + 1), np.ones((n, w), dtype), False, lane,
          np.array([0, 0, -9.8], dtype), np.ones((si.size, w), dtype), z(8, 2),
          np.ones((n + 1, 8), dtype), dtype(1e-3), np.array([n], np.int64), np.zeros(1, np.int64),
          np.zeros((w, 1, 8, 3)), np.zeros((w, 1, 8, 3)), 0, 0, n, 0)  # fmt: skip
    asm = next(iter(steps.inspect_asm().values()))
    packed = re.findall(rf"^\s*v(sqrt|div|mul|add|sub|fmadd\w*)({suffix})\s.*%[yz]mm", asm, re.M)
    ops = [op for op, _ in packed]
    # every spring's and tether's length and reciprocal, for several lanes at once
    assert "sqrt" in ops, "the square roots are not packed"
    assert "div" in ops, "the reciprocals are not packed"
    assert len(packed) >= 400, f"only {len(packed)} packed {suffix} ops in the fused kernel"
    # per vector of lanes: a length for each of the 16 springs and 8 tethers, and the
    # tethers' 8 rest lengths unless every lane shares them (read from the table)
    n_sqrt = 24 if shared_rest else 32
    assert ops.count("sqrt") % n_sqrt == 0 and ops.count("sqrt") > 0, ops.count("sqrt")
    # every load of the lane loop is contiguous: a runtime row offset inside its index made
    # Numba's negative-index wraparound a per-lane gather (7 of them a vector)
    assert "gather" not in asm, "the lane loop gathers"
    if contract and _cpu_has("fma"):  # the float32 kernel's multiply-adds fused
        assert any(op.startswith("fmadd") for op in ops), "no packed FMA in the float32 kernel"
    elif not contract:
        assert not any(op.startswith("fmadd") for op in ops), "float64 must not fuse"


def _cpu_has(flag: str) -> bool:
    with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
        return f" {flag}" in f.read()
