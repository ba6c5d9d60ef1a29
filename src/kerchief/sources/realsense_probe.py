"""A RealSense recording read once in a child process before kerchief reads it.

A forged chunk size can crash librealsense (SIGSEGV) or make it allocate without end; in a
child that is a one-line error here, not the death of kerchief.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from kerchief.errors import DataError
from kerchief.fileio.safe_io import escaped

_PROBE_ENV = "KERCHIEF_REALSENSE_PROBE"
PROBE_TIMEOUT_S = 600.0


def probe_recording(path: Path) -> None:
    """Read the whole recording once in a child process; DataError when the library
    crashed or hung there. Errors the child raises on purpose are left to the real read,
    which raises them again with their own message."""
    if os.environ.get(_PROBE_ENV):
        return  # this is the child
    code = (
        "import sys; from kerchief.sources.realsense import RealSenseSource as S\n"
        "try:\n s = S(file=sys.argv[1])\n with s:\n  while s.read(timeout_s=5.0) is not None: pass\n"
        "except Exception: sys.exit(3)\n"
    )
    env = {**os.environ, _PROBE_ENV: "1"}
    try:
        done = subprocess.run(
            [sys.executable, "-c", code, str(path)], env=env, timeout=PROBE_TIMEOUT_S,
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        raise DataError(
            f"{escaped(str(path))}: reading the recording took more than "
            f"{PROBE_TIMEOUT_S:g} s (damaged?); not imported"
        ) from None
    if done.returncode < 0 or done.returncode not in (0, 1, 2, 3):
        how = (
            signal.Signals(-done.returncode).name
            if done.returncode < 0 and -done.returncode in signal.valid_signals()
            else f"exit {done.returncode}"
        )
        raise DataError(
            f"{escaped(str(path))}: librealsense crashed reading this recording ({how}); the "
            "file is damaged or forged, nothing imported"
        )
