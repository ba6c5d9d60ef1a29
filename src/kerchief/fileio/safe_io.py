"""Reading session files without trusting them: paths stay inside the session folder,
reads are bounded, and an image's size is read from its header before it is decoded.

A session may come from anyone. ``frames.csv`` could name ``/etc/passwd``, ``../../x`` or a
symlink leading out of the folder; ``session.json`` could be a link to ``/dev/zero``; a
1.7 MB PNG can declare 30000 x 30000 pixels (3.8 GB once decoded). Each such case is
refused with a reason (a string the caller turns into a counted problem or an error).
"""

from __future__ import annotations

import json
import os
import stat
import struct
import tomllib
from pathlib import Path, PurePosixPath
from typing import Any

from kerchief.errors import ConfigError, SessionError

# the largest image kerchief decodes when no expected size is known (a 8K x 8K frame)
MAX_IMAGE_PIXELS = 8192 * 8192
MAX_UNKNOWN_IMAGE_BYTES = 256 * 1024 * 1024
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class PathGuard:
    """Checks that relative names resolve inside ``root`` (symlinks followed).

    Resolved folders are cached, so a check costs one ``lstat`` per file.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self._real_root = os.path.realpath(self.root)
        self._dirs: dict[str, bool] = {}

    def _within(self, real: str) -> bool:
        return real == self._real_root or real.startswith(self._real_root.rstrip(os.sep) + os.sep)

    def problem(self, rel: str) -> str | None:
        """Why ``rel`` may not be read from this folder, or None when it may."""
        if not rel or "\0" in rel:
            return "an empty or invalid path"
        pure = PurePosixPath(rel.replace("\\", "/"))
        if pure.is_absolute() or (len(rel) > 1 and rel[1] == ":"):
            return f"{rel!r} is an absolute path"
        if ".." in pure.parts:
            return f"{rel!r} climbs out with '..'"
        parent = str(pure.parent)
        inside = self._dirs.get(parent)
        if inside is None:
            inside = self._within(os.path.realpath(self.root / parent))
            self._dirs[parent] = inside
        if not inside:
            return f"{rel!r} lies in a folder linked to outside the session"
        full = self.root / rel
        try:
            st = os.lstat(full)
        except OSError:
            return None  # missing: the reader reports it as a missing file
        if stat.S_ISLNK(st.st_mode) and not self._within(os.path.realpath(full)):
            return f"{rel!r} is a link to outside the session"
        return None


def read_bounded(path: str | os.PathLike, max_bytes: int, what: str = "file") -> bytes:
    """The content of a regular file of at most ``max_bytes``; OSError/ValueError otherwise.

    A device, FIFO or socket (``/dev/zero``, a named pipe) is refused before it is opened:
    reading one would never end or never start.
    """
    path = Path(path)
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path.name}: {what} is not a regular file")
    if st.st_size > max_bytes:
        raise ValueError(f"{path.name}: {what} of {st.st_size} bytes exceeds {max_bytes}")
    with open(path, "rb") as f:
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{path.name}: {what} grew beyond {max_bytes} bytes while read")
    return data


def check_regular(path: str | os.PathLike, what: str) -> str | None:
    """Why ``path`` cannot be read as a regular file, or None."""
    try:
        st = os.stat(path)
    except OSError as err:
        return f"{what} unreadable ({err.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return f"{what} is not a regular file"
    return None


def image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding; None if not found."""
    if data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) >= 24 and data[12:16] == b"IHDR":
        return struct.unpack(">II", data[16:24])
    if data.startswith(b"\xff\xd8"):
        return _jpeg_size(data)
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        length = struct.unpack(">H", data[pos + 2 : pos + 4])[0]
        if marker in _JPEG_SOF:
            if pos + 9 > n:
                return None
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return width, height
        if marker == 0xDA or length < 2:  # scan data before any frame header: malformed
            return None
        pos += 2 + length
    return None


# the largest file of each kind a user may name (a real one is a small fraction of this)
INPUT_LIMITS: dict[str, int] = {
    "rig file": 1 << 20,
    "DBC file": 8 << 20,
    "calibration file": 1 << 20,
    "sim-params file": 4 << 20,
    "protocol file": 1 << 20,
    "image list": 64 << 20,
    "image file": 256 << 20,
    "JSON": 16 << 20,
}
# how deep a user's JSON or TOML may nest: the deepest real one has 4 levels
MAX_NESTING = 32


def read_input(path: str | os.PathLike, kind: str, max_bytes: int | None = None) -> bytes:
    """The bytes of a user-named input file; ConfigError (one line, naming the file) for a
    missing file, a folder, a device, a FIFO or socket (``/dev/zero``, a named pipe: refused
    before it is opened) or a file larger than the cap of its ``kind``."""
    cap = INPUT_LIMITS.get(kind, INPUT_LIMITS["JSON"]) if max_bytes is None else max_bytes
    shown = escaped(str(path))
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(f"{kind} {shown} does not exist") from None
    except OSError as err:
        raise ConfigError(f"{kind} {shown}: cannot be read ({err.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{kind} {shown}: not a regular file (a device, FIFO or folder)")
    if st.st_size > cap:
        raise ConfigError(
            f"{kind} {shown}: {st.st_size} bytes, more than the {cap} a {kind} may have"
        )
    try:
        with open(path, "rb") as f:
            data = f.read(cap + 1)
    except OSError as err:
        raise ConfigError(f"{kind} {shown}: cannot be read ({err.strerror})") from None
    if len(data) > cap:
        raise ConfigError(f"{kind} {shown}: grew beyond {cap} bytes while read")
    return data


def nesting_problem(obj: Any, max_depth: int = MAX_NESTING) -> str | None:
    """Why ``obj`` (parsed JSON/TOML) nests too deep, or None; iterative, never recursing."""
    stack = [(obj, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth > max_depth:
                return f"nests deeper than {max_depth} levels"
            values = item.values() if isinstance(item, dict) else item
            stack.extend((v, depth + 1) for v in values if isinstance(v, (dict, list)))
    return None


def parse_json(data: bytes | str, origin: str, max_depth: int = MAX_NESTING) -> Any:
    """JSON text parsed with kerchief's bounds: nesting at most ``max_depth``; NaN and
    infinities refused (JSON has none); a ConfigError naming ``origin`` otherwise."""

    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    try:
        obj = json.loads(data, parse_constant=no_constant)
    except RecursionError:
        raise ConfigError(f"{origin}: nests deeper than {max_depth} levels") from None
    except (ValueError, UnicodeDecodeError) as exc:
        why = " ".join(str(exc).split())
        raise ConfigError(f"{origin} is not valid JSON ({why})") from None
    problem = nesting_problem(obj, max_depth)
    if problem:
        raise ConfigError(f"{origin}: {problem}")
    return obj


def parse_toml(data: bytes | str, origin: str, max_depth: int = MAX_NESTING) -> Any:
    """TOML text parsed with kerchief's bounds (as :func:`parse_json`)."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        obj = tomllib.loads(text)
    except RecursionError:
        raise ConfigError(f"{origin}: nests deeper than {max_depth} levels") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        why = " ".join(str(exc).split())
        raise ConfigError(f"{origin} is not valid TOML ({why})") from None
    problem = nesting_problem(obj, max_depth)
    if problem:
        raise ConfigError(f"{origin}: {problem}")
    return obj


def escaped(text: str) -> str:
    """``text`` safe to print on a terminal: control characters (escape sequences, newlines)
    written as Python escapes, everything else as it is."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def confined(root: str | os.PathLike, rel: str, what: str = "session") -> Path:
    """``root / rel`` once the guard has checked it stays inside ``root``; SessionError
    (naming the path) otherwise. Call it before opening, reading or writing the path."""
    problem = PathGuard(root).problem(rel)
    if problem:
        raise SessionError(f"{escaped(str(root))}: {escaped(problem)}; refused")
    return Path(root) / rel
