"""Atomic writes of files (temp file in the same folder + rename) and of folders (staging
folder + swap), stale temp cleanup, and an exclusive lock on an output: the one scheme for
everything kerchief writes.

A reader never sees a half-written file: either the old content or the new one. The temp
file sits in the target's folder so the final ``os.replace`` never crosses a file system;
its name carries the writer's pid (``.NAME.PID-RANDOM.tmp.EXT``) so a later run can tell
a dead writer's leftover from a live writer's file. The result gets the permissions any
new file gets (``0666`` less the umask), not ``mkstemp``'s private ``0600``.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import glob
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from kerchief.errors import OutputBusy

_TEMP_NAME = re.compile(r"^\..+\.(\d+)-[^.]+\.tmp")
# folders a writer builds beside its target (.NAME.PID-staging) or moves aside (.NAME.PID-old)
_TEMP_DIR = re.compile(r"^\..+\.(\d+)-(staging|old)$")


def _umask() -> int:
    try:  # Linux >= 4.7 reports it without changing it
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_file_mode() -> int:
    """The mode ``open(..., "w")`` would give a new file here."""
    return 0o666 & ~_umask()


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` still runs. A zombie (killed, not yet reaped: in a container
    whose init does not reap, it may stay so) is dead: it writes nothing any more."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        pass
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # no procfs (macOS): the signal test is all there is
        return True
    return stat.rsplit(")", 1)[-1].split()[:1] != ["Z"]


def temp_path_next_to(target: str | os.PathLike) -> Path:
    """A new, empty temp file beside ``target`` (``.NAME.PID-RANDOM.tmp.EXT``) with the
    permissions a new file gets here; the caller renames it onto ``target`` (``os.replace``)
    when complete, or deletes it. For writers that keep a file open across calls (the Rerun
    sink); a block that writes at once uses :func:`atomic_path`."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.name}.{os.getpid()}-", suffix=".tmp" + target.suffix, dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        os.chmod(tmp, new_file_mode())  # not mkstemp's private 0600
    except OSError:
        tmp.unlink()
        raise
    return tmp


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path next to ``target``; on success it is renamed onto ``target``.

    Use it for writers that want a path (pyarrow, cv2, rerun): write to the yielded path,
    and the rename happens when the block exits without an exception.
    """
    target = Path(target)
    tmp = temp_path_next_to(target)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(target: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically (fsynced before the rename)."""
    with atomic_path(target) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    return Path(target)


def atomic_write_text(target: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(target, text.encode("utf-8"))


def atomic_write_json(target: str | os.PathLike, obj: Any, indent: int = 2) -> Path:
    return atomic_write_text(target, json.dumps(obj, indent=indent, sort_keys=False) + "\n")


def staging_dir(target: str | os.PathLike) -> Path:
    """The folder a writer builds ``target``'s new content in, beside it:
    ``.NAME.PID-staging`` (its path only; :func:`swap_dir` puts it in place when complete)."""
    target = Path(os.path.abspath(target))
    return target.parent / f".{target.name}.{os.getpid()}-staging"


def swap_dir(staging: str | os.PathLike, target: str | os.PathLike) -> None:
    """Put the complete folder ``staging`` in ``target``'s place. The old content is moved
    aside first (``.NAME.PID-old``) and deleted after, so a kill between the two renames
    leaves it whole there (:func:`dir_leftovers` finds it)."""
    target = Path(os.path.abspath(target))
    old = target.parent / f".{target.name}.{os.getpid()}-old"
    if target.exists():
        os.replace(target, old)
    os.replace(staging, target)
    shutil.rmtree(old, ignore_errors=True)


def dir_leftovers(target: str | os.PathLike) -> list[tuple[Path, str]]:
    """(folder, "staging" | "old") that writers who died (a kill -9) left beside ``target``;
    a live writer's are not listed."""
    target = Path(os.path.abspath(target))
    out = []
    for path in sorted(target.parent.glob(f".{glob.escape(target.name)}.*-*")):
        m = _TEMP_DIR.match(path.name)
        if m is None or path.name != f".{target.name}.{m.group(1)}-{m.group(2)}":
            continue
        if path.is_dir() and not path.is_symlink() and not pid_alive(int(m.group(1))):
            out.append((path, m.group(2)))
    return out


def remove_stale_temps(
    folder: str | os.PathLike, recursive: bool = True, *, untagged: bool = False
) -> int:
    """Delete the temp files (``.NAME.PID-RANDOM.tmp*``) and staging folders
    (``.NAME.PID-staging``, ``.NAME.PID-old``) whose writer is dead; returns the count. Those
    of a live process (another run writing the same folder) are left alone. ``untagged``:
    also delete temp files without a pid in their name (older writers); only safe while
    holding the folder's :func:`output_lock`.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    removed = 0
    for path in sorted(folder.rglob(".*-*") if recursive else folder.glob(".*-*")):
        m = _TEMP_DIR.match(path.name)
        if m and path.is_dir() and not path.is_symlink() and not pid_alive(int(m.group(1))):
            shutil.rmtree(path, ignore_errors=True)
            removed += 1
    for path in folder.rglob(".*.tmp*") if recursive else folder.glob(".*.tmp*"):
        m = _TEMP_NAME.match(path.name)
        if m is None and not (untagged and ".tmp" in path.name):
            continue
        if (m is not None and pid_alive(int(m.group(1)))) or not path.is_file():
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed += 1
    return removed


def lock_path(target: str | os.PathLike) -> Path:
    target = Path(os.path.abspath(target))
    return target.parent / f".{target.name}.kerchief-lock"


@contextlib.contextmanager
def output_lock(target: str | os.PathLike, what: str = "output") -> Iterator[Path]:
    """Hold an exclusive lock on ``target`` (a file beside it) for the block.

    A second writer gets an OutputBusy (a ConfigError) naming the holder's pid instead of racing the first.
    The lock is the kernel's (``flock``): a killed holder releases it, no stale lock stays.
    """
    path = lock_path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, new_file_mode())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            if err.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            raise OutputBusy(
                f"{Path(target)}: another kerchief process (pid {holder}) is writing this "
                f"{what}; wait for it to finish, or choose another output"
            ) from None
        try:  # the holder before us may have removed the file: lock the one on disk
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        os.close(fd)
