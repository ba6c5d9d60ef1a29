"""Shared test helpers: skip (with the reason) where a library or program a test needs is missing.

``pytest.importorskip`` only skips a ``ModuleNotFoundError``; a wheel that is installed but
whose shared library is absent (pyrealsense2 without libusb) raises ``ImportError`` or
``OSError`` at import, which must skip as well, not fail, on a fresh machine.
"""

from __future__ import annotations

import ctypes
import functools
import os
import shutil
import subprocess
from pathlib import Path

import pytest

VULKAN_LOADER = "libvulkan.so.1"
# where Vulkan loaders look for installable client drivers (Mesa's lavapipe among them)
ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")


@functools.cache
def pyrealsense2_problem() -> str | None:
    """Why ``import pyrealsense2`` cannot work here, or None when it does."""
    try:
        import pyrealsense2  # noqa: F401
    except (ImportError, OSError) as exc:
        return f"pyrealsense2 unusable here ({type(exc).__name__}: {exc}); needs kerchief[realsense] and libusb-1.0"
    return None


@functools.cache
def vulkan_problem() -> str | None:
    """Why a Vulkan device (e.g. Mesa's software rasteriser) cannot be opened, or None."""
    try:
        ctypes.CDLL(VULKAN_LOADER)
    except OSError as exc:
        return f"no usable Vulkan loader ({exc}); install libvulkan1 and mesa-vulkan-drivers"
    listed = os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    if listed:
        icds = [Path(p) for p in listed.split(os.pathsep) if p]
    else:
        icds = [p for d in ICD_DIRS if Path(d).is_dir() for p in Path(d).glob("*.json")]
    if not any(p.is_file() and p.stat().st_size > 0 for p in icds):
        return "no Vulkan driver (ICD) installed; install mesa-vulkan-drivers"
    return None


CHROMIUM_NAMES = ("chromium", "chromium-browser")


@functools.cache
def chromium_problem() -> str | None:
    """Why no headless Chromium can be started here, or None when one can."""
    found = [shutil.which(n) for n in CHROMIUM_NAMES]
    binary = next((b for b in found if b), None)
    if binary is None:
        return "no chromium on PATH; install Debian's chromium package (.ci/run does)"
    try:
        run = subprocess.run([binary, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{binary} cannot run ({type(exc).__name__}: {exc})"
    if run.returncode != 0 or "chrom" not in run.stdout.lower():
        return f"{binary} --version failed (exit {run.returncode}): {run.stderr.strip()[-200:]}"
    return None


@pytest.fixture
def requires_chromium() -> str:
    """The path of a runnable Chromium; the test skips with the reason where there is none."""
    reason = chromium_problem()
    if reason:
        pytest.skip(reason)
    return next(b for b in (shutil.which(n) for n in CHROMIUM_NAMES) if b)


@pytest.fixture
def requires_pyrealsense2():
    """The ``pyrealsense2`` module; the test skips with the reason where it cannot load."""
    reason = pyrealsense2_problem()
    if reason:
        pytest.skip(reason)
    import pyrealsense2

    return pyrealsense2


@pytest.fixture
def requires_vulkan() -> None:
    """Skip with the reason where no Vulkan loader and driver are installed."""
    reason = vulkan_problem()
    if reason:
        pytest.skip(reason)


@pytest.fixture(scope="session")
def small_twin_session(tmp_path_factory):
    """One small twin session per test run (160x120, 1 s, accel, seed 3), shared by the
    tests that only read a session; a test that writes into one copies it first
    (``session_copies.copy_session``)."""
    from kerchief.twin.config import TwinCamera, TwinConfig
    from kerchief.twin.run import record_twin_session

    root = tmp_path_factory.mktemp("shared-twin") / "small"
    cfg = TwinConfig(camera=TwinCamera(width=160, height=120))
    record_twin_session(root, "accel", duration_s=1.0, seed=3, config=cfg)
    return root
