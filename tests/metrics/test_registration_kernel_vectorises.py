"""The registration's per-row footprint pass compiles to packed vector code (x86 with AVX).

Its loop is written branch-free (selects only) so LLVM can pack it; a branch slipped into it
would silently turn it scalar and double the registration's cost. Read from the machine
code Numba generates for this CPU, so it skips where there are no AVX registers to look for.
"""

from __future__ import annotations

import re

import numba
import numpy as np

from kerchief.metrics import registration_kernel as rk
from machine_code import needs_avx


@needs_avx
def test_the_footprint_pass_is_packed_vector_code():
    boxes = numba.njit(nogil=True, error_model="numpy")(rk._boxes.py_func)  # uncached: asm
    n = 64
    i32 = [np.zeros(n, np.int32) for _ in range(4)]
    ax = np.linspace(-0.5, 0.5, n)
    boxes(np.full(n, 1000, np.uint16), ax, ax * 0.0, ax * 0.01, np.array([0.0, 0.1, 1.0]),
          np.array([0.015, 0.0, 0.0]), np.array([1e-3, 1e-3, 1e-5]),
          np.array([613.0, 613.0, 320.0, 240.0]), 640, 480, 0.001, True, 1e-6, 16,
          *i32, np.zeros(n, np.uint16))  # fmt: skip
    asm = next(iter(boxes.inspect_asm().values()))
    packed = re.findall(r"^\s*v(div|mul|add|sub|min|max|rndscale|round)pd\s.*%[yz]mm", asm, re.M)
    # the two reciprocals and the floor/ceil of the footprint corners, 4 or 8 lanes at once
    assert any(op == "div" for op in packed), "the reciprocals are not packed"
    assert any(op in ("rndscale", "round") for op in packed), "floor/ceil are not packed"
    assert len(packed) >= 20, f"only {len(packed)} packed double ops in the footprint pass"


@needs_avx
def test_the_measuring_passes_blur_in_packed_vector_code():
    """The area's grid Gaussian (both passes) and the soft edge's column sums: a slice or
    index change that made their row loops scalar would cost the measuring pass ~2x."""
    from kerchief.metrics import gauss_kernel as ak
    from kerchief.segmentation import soft_edge_kernel as sk

    def packed_ops(py_func, *args) -> int:
        fn = numba.njit(nogil=True, error_model="numpy")(py_func)  # uncached: asm
        fn(*args)
        asm = next(iter(fn.inspect_asm().values()))
        return len(re.findall(r"^\s*v(fmadd\w*|mul|add)pd\s.*%[yz]mm", asm, re.M))

    g, grid = ak.gaussian_taps(2.0), np.zeros((20, 40))
    lo, hi = np.zeros(20, np.int64), np.full(20, 20, np.int64)
    assert packed_ops(ak.blur_rows.py_func, grid, grid.copy(), 2, g, lo, hi) >= 8
    assert packed_ops(ak.blur_cols.py_func, grid, grid.copy(), 2, g, lo, hi) >= 8
    planes, w = np.zeros((3, 30, 30), np.uint8), np.zeros((30, 30), np.uint8)
    acc = np.zeros((8, 30))
    assert (
        packed_ops(sk._vertical.py_func, planes, w, w, 10, 2, 20, ak.gaussian_taps(4.0), acc) >= 8
    )
