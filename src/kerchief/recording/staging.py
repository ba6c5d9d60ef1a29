"""A new session built in a hidden sibling folder and renamed into place when complete.

``import folder`` and ``import realsense`` write through it: a kill, Ctrl-C or a full disk
leaves the target as it was (no session, or the empty folder the user made), and the
next run removes the dead run's staging folder and starts again.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from kerchief.errors import SessionError
from kerchief.fileio.atomic import remove_stale_temps
from kerchief.fileio.safe_io import escaped


def check_new_session_folder(target: Path) -> None:
    """Refuse a ``--out`` that is a file, holds a session, or holds anything else."""
    shown = escaped(str(target))
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise SessionError(f"{shown}: exists and is not a folder; choose another --out")
    if (target / "session.json").exists():
        raise SessionError(f"{shown}: already holds a session (choose another --out)")
    if target.is_dir() and any(target.iterdir()):
        raise SessionError(
            f"{shown}: not empty and not a session folder; its files are not overwritten "
            "(choose a new or empty --out)"
        )


@contextlib.contextmanager
def staging_folder(target: Path) -> Iterator[Path]:
    """Yield an empty folder beside ``target``; renamed onto it when the block succeeds,
    removed when it fails."""
    target = Path(os.path.abspath(target))
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(target.parent, recursive=False)  # a killed import's staging folder
    staging = target.parent / f".{target.name}.{os.getpid()}-staging"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        yield staging
        check_new_session_folder(target)  # nothing appeared there meanwhile
        if target.is_dir():
            target.rmdir()  # the empty folder the user made: the session takes its place
        os.rename(staging, target)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
