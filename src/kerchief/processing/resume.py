"""What a processed session's outputs depend on, so a rerun can skip an up-to-date session.

Each processed session's ``derived/summary.json`` records the hash of its inputs (manifest,
frame index, CAN log, stored rig and its DBC; per frame file its name, size and
nanosecond mtime, and its content while that is cheap) and of the processing
options; temp files a killed run left behind are removed before a session is processed again.
"""

from __future__ import annotations

import hashlib
import json
import stat
from pathlib import Path
from typing import Any

from kerchief import __version__
from kerchief.fileio.atomic import remove_stale_temps
from kerchief.fileio.safe_io import PathGuard, check_regular

HASHED_FILES = ("session.json", "frames.csv", "can.blf", "rig/rig.json", "rig/wrist.dbc")
FRAMES_DIR = "frames"
# the frame files of a session are content-hashed up to this total (about 10 s of twin frames)
CONTENT_HASH_BYTES = 64 << 20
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
    _hash_frames(h, session_dir, guard)
    return h.hexdigest()


def _hash_frames(h: Any, session_dir: Path, guard: PathGuard) -> None:
    """Each frame file's name, size and nanosecond mtime (what git's index compares), and
    its content while the session's frames total at most CONTENT_HASH_BYTES (cheap: a
    short session), so an image changed at the same size is processed again."""
    if guard.problem(FRAMES_DIR) or not (session_dir / FRAMES_DIR).is_dir():
        h.update(b"no readable frames folder")
        return
    budget = CONTENT_HASH_BYTES
    for path in sorted((session_dir / FRAMES_DIR).rglob("*")):
        rel = path.relative_to(session_dir).as_posix()
        refused = guard.problem(rel)
        if refused:  # a link out is never followed, not even to stat it
            h.update(f"{rel}:{refused}".encode())
            continue
        try:
            st = path.stat()
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode):
            continue
        h.update(f"{rel}:{st.st_size}:{st.st_mtime_ns}".encode())
        if st.st_size <= budget:
            budget -= st.st_size
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)


def remove_stale_temp_files(session_dir: Path) -> int:
    """Delete temp files a killed run left in ``derived/`` (a live run's stay); the count."""
    return remove_stale_temps(Path(session_dir) / "derived")


def is_up_to_date(session_dir: Path, digest: str) -> bool:
    summary = Path(session_dir) / "derived" / SUMMARY_NAME
    try:
        return json.loads(summary.read_text()).get("inputs_hash") == digest
    except (OSError, ValueError):
        return False
