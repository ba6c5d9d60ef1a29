"""Private copies of the shared test sessions (conftest.py records them once per run)."""

from __future__ import annotations

import shutil
from pathlib import Path


def copy_session(session: Path, target: Path) -> Path:
    """A private copy of a shared session (outputs in ``derived/`` left out)."""
    shutil.copytree(session, target, ignore=shutil.ignore_patterns("derived"))
    (target / "derived").mkdir(exist_ok=True)
    return target
