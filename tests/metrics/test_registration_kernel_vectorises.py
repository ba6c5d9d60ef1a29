"""The registration's per-row footprint pass compiles to packed vector code (x86 with AVX).

Its loop is written branch-free (selects only) in float32 so LLVM can pack it 16 lanes wide;
a branch or a float64 constant slipped into it would silently turn it scalar or half as
wide and double the registration's cost; the splat's min is one packed 4-lane operation.
Read from the machine code Numba generates for this CPU, so it skips where there are no AVX
registers to look for.
"""

from __future__ import annotations

import re

import numba
import numpy as np

from kerchief.metrics import registration_kernel as rk
from kerchief.metrics.registration import ray_tables
from kerchief.types import Intrinsics
from machine_code import needs_avx


def _asm(py_func, *args) -> str:
    fn = numba.njit(nogil=True, error_model="numpy")(py_func)  # uncached: asm
    fn(*args)
    return next(iter(fn.inspect_asm().values()))


def _row(n: int) -> tuple:
    """One depth row's outputs: first pixel, columns - 1, rows - 1, z."""
    return np.zeros(n, np.int32), np.zeros(n, np.int8), np.zeros(n, np.int8), np.zeros(n, np.uint16)


@needs_avx
def test_the_footprint_pass_is_packed_float32_vector_code():
    k = Intrinsics(64, 48, 390.0, 390.0, 32.0, 24.0, 0.001)
    col, row, t, offsets = ray_tables(k, k, np.eye(3), [0.015, 0.0, 0.0])
    asm = _asm(rk._boxes.py_func, np.full(64, 1000, np.uint16), col, row[0], row[1], t,
               offsets, 64, 48, True, 16, *_row(64), 0, 64)  # fmt: skip
    packed = re.findall(r"^\s*v(div|mul|add|sub|min|max|rndscale|round)ps\s.*%[yz]mm", asm, re.M)
    # the two reciprocals and the floor/ceil of the footprint corners, 8 or 16 lanes at once
    assert any(op == "div" for op in packed), "the reciprocals are not packed"
    assert any(op in ("rndscale", "round") for op in packed), "floor/ceil are not packed"
    assert len(packed) >= 20, f"only {len(packed)} packed float32 ops in the footprint pass"
    # a float64 constant slipped in would promote the lanes to half as many doubles
    doubles = re.findall(r"^\s*v(cvtps2pd|\w+pd\s.*%[yz]mm)", asm, re.M)
    assert not doubles, f"float64 work in the float32 pass: {doubles[:3]}"


@needs_avx
def test_the_splat_mins_four_lanes_at_once():
    zbuf = np.full(64 * 8, 0xFFFF, np.uint16)
    bases, sxs, sys_, qs = _row(8)
    asm = _asm(rk._splat.py_func, zbuf, 64, 3, bases, sxs, sys_, qs)
    assert re.search(r"^\s*v?pminuw\s.*%xmm", asm, re.M), "the splat's min is not packed"
    # the 3-row block: one 64-bit store of four lanes per row (not three 16-bit stores)
    wide = re.findall(r"^\s*v?movq\s+%xmm\d+, \S*\(", asm, re.M)
    assert len(wide) >= 3, f"{len(wide)} 64-bit stores in the splat"


@needs_avx
def test_the_measuring_passes_blur_in_packed_vector_code():
    """The area's grid Gaussian (both passes), its normalised values, and the soft edge's
    vertical and horizontal sums: a slice or index change that made their row loops scalar
    would cost the measuring pass ~2x."""
    from kerchief.metrics import area_kernel as ar
    from kerchief.metrics import gauss_kernel as ak
    from kerchief.segmentation import soft_edge_kernel as sk

    def packed_ops(py_func, *args, ops: str = "fmadd\\w*|mul|add") -> int:
        fn = numba.njit(nogil=True, error_model="numpy")(py_func)  # uncached: asm
        fn(*args)
        asm = next(iter(fn.inspect_asm().values()))
        return len(re.findall(rf"^\s*v({ops})pd\s.*%[yz]mm", asm, re.M))

    g, grid = ak.gaussian_taps(2.0), np.zeros((20, 40))
    lo, hi = np.zeros(20, np.int64), np.full(20, 20, np.int64)
    assert packed_ops(ak.blur_rows.py_func, grid, grid.copy(), 2, g, lo, hi) >= 8
    assert packed_ops(ak.blur_cols.py_func, grid, grid.copy(), 2, g, lo, hi) >= 8
    flat = grid.ravel()
    assert packed_ops(ar._smooth_run.py_func, flat, flat.copy(), 0, 200, ops="div") >= 1
    w, g4 = 30, ak.gaussian_taps(4.0)
    planes, acc = np.zeros((30, w * sk.CHANNELS), np.uint8), np.zeros(w * sk.CHANNELS)
    assert packed_ops(sk._vertical.py_func, planes, 10, 2, 20, g4, acc) >= 2
    assert packed_ops(sk._horizontal.py_func, acc, 12, 18, w, g4, acc.copy()) >= 2
