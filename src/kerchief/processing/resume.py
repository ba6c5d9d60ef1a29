"""What a processed session's outputs depend on, so a rerun can skip an up-to-date session.

Each processed session's ``derived/summary.json`` records the hash of its inputs (manifest,
frame index, CAN log, stored rig and its DBC, the frame files' names and sizes) and of the processing
options; temp files a killed run left behind are removed before a session is processed again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from kerchief import __version__
from kerchief.fileio.atomic import remove_stale_temps
from kerchief.fileio.safe_io import PathGuard, check_regular

HASHED_FILES = ("session.json", "frames.csv", "can.blf", "rig/rig.json", "rig/wrist.dbc")
SUMMARY_NAME = "summary.json"


def inputs_hash(session_dir: Path, options: dict[str, Any]) -> str:
    """Hash of what a session's outputs depend on: its input files and the options."""
    h = hashlib.sha256()
    hashed = {k: v for k, v in options.items() if k != "sam2_device"}  # where, not what
    h.update(json.dumps({"kerchief": __version__, **hashed}, sort_keys=True).encode())
    session_dir = Path(session_dir)
    guard = PathGuard(session_dir)
    for name in HASHED_FILES:
        path = session_dir / name
        h.update(name.encode())
        if not (path.exists() or path.is_symlink()):
            continue
        refused = guard.problem(name) or check_regular(path, name)
        if refused:  # a link out or to /dev/zero is never read (the reader refuses it too)
            h.update(refused.encode())
            continue
        if path.exists():
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
    frames = session_dir / "frames"
    if frames.is_dir():
        for path in sorted(frames.rglob("*")):
            if path.is_file():
                h.update(f"{path.relative_to(session_dir)}:{path.stat().st_size}".encode())
    return h.hexdigest()


def remove_stale_temp_files(session_dir: Path) -> int:
    """Delete temp files a killed run left in ``derived/`` (a live run's stay); the count."""
    return remove_stale_temps(Path(session_dir) / "derived")


def is_up_to_date(session_dir: Path, digest: str) -> bool:
    summary = Path(session_dir) / "derived" / SUMMARY_NAME
    try:
        return json.loads(summary.read_text()).get("inputs_hash") == digest
    except (OSError, ValueError):
        return False
