"""Skip marker for the tests that read Numba's machine code for packed vector instructions."""

from __future__ import annotations

import platform

import pytest


def _cpu_has_avx() -> bool:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            return " avx" in f.read()
    except OSError:
        return False


needs_avx = pytest.mark.skipif(
    platform.machine() not in ("x86_64", "AMD64") or not _cpu_has_avx(),
    reason="needs an x86-64 CPU with AVX (packed ymm/zmm registers) to inspect",
)
