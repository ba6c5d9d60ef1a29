"""Stream a session folder back: frames one at a time, CAN messages one at a time.

Nothing is loaded whole. Whatever is damaged (a corrupt image, a truncated or malformed
index row, a timestamp that goes backwards, a cut CAN log) is skipped, counted and
described in :attr:`SessionReader.problems`; the rest of the session still reads.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import cv2
import numpy as np

from kerchief.capture.can_io import CAN_LOG_NAME
from kerchief.capture.can_log_read import CanReadResult, read_blf
from kerchief.capture.manifest import MANIFEST_NAME, SessionManifest, read_manifest
from kerchief.capture.problems import Problems
from kerchief.capture.session_writer import DERIVED_DIR, INDEX_COLUMNS, INDEX_NAME
from kerchief.control.bulk_decode import RawFrames
from kerchief.errors import SessionError
from kerchief.fileio.safe_io import (
    MAX_IMAGE_PIXELS,
    MAX_UNKNOWN_IMAGE_BYTES,
    PathGuard,
    check_regular,
    image_size,
    read_bounded,
)
from kerchief.types import Frame

MAX_INDEX_LINE_BYTES = 4096
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


@dataclass(frozen=True)
class IndexRow:
    index: int
    device_t_ns: int
    host_t_ns: int
    color_file: str
    depth_file: str


class SessionReader:
    """Read-only view of a session folder; validates the manifest on open."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.root = Path(path)
        if not self.root.is_dir():
            raise SessionError(f"{self.root}: not a session folder")
        self.guard = PathGuard(self.root)
        outside = self.guard.problem(MANIFEST_NAME)
        if outside:
            raise SessionError(f"{self.root}: {outside}; refused")
        self.manifest: SessionManifest = read_manifest(self.root)
        index = self.root / INDEX_NAME
        if not index.exists() and not index.is_symlink():
            raise SessionError(f"{self.root}: no {INDEX_NAME} (frame index) in the session")
        why = self.guard.problem(INDEX_NAME) or check_regular(index, INDEX_NAME)
        if why:
            raise SessionError(f"{self.root}: {why}; refused")
        color, depth = self.manifest.camera.color, self.manifest.camera.depth
        self.frame_hw = (color.height, color.width)  # what every color image must be
        self.depth_hw = (depth.height, depth.width)
        self.problems = Problems()
        self.can_result = CanReadResult(problems=self.problems)

    @property
    def derived_dir(self) -> Path:
        """``derived/``, once the guard has checked it is no link out of the session (a
        process writing there would write into another session)."""
        outside = self.guard.problem(DERIVED_DIR)
        if outside:
            raise SessionError(f"{self.root}: {outside}; refused")
        return self.root / DERIVED_DIR

    @property
    def can_path(self) -> Path:
        return self.root / CAN_LOG_NAME

    def index_rows(self, problems: Problems | None = None) -> Iterator[IndexRow]:
        """Valid index rows in order; malformed and non-monotonic rows are skipped, counted."""
        problems = self.problems if problems is None else problems
        last_host = None
        seen: set[int] = set()
        with open(self.root / INDEX_NAME, "rb") as f:
            head = f.readline(MAX_INDEX_LINE_BYTES).decode("utf-8", "replace")
            header = head.rstrip("\r\n").split(",")
            if tuple(header) != INDEX_COLUMNS:
                raise SessionError(
                    f"{self.root / INDEX_NAME}: header {header[:8]} is not {list(INDEX_COLUMNS)}"
                )
            line_no = 1
            while raw := f.readline(MAX_INDEX_LINE_BYTES):
                line_no += 1
                if not raw.endswith(b"\n"):
                    if len(raw) < MAX_INDEX_LINE_BYTES:
                        problems.add(
                            "truncated_index",
                            f"{INDEX_NAME} line {line_no}: truncated last row {raw[:80]!r}; skipped",
                        )
                        break
                    while (more := f.readline(MAX_INDEX_LINE_BYTES)) and not more.endswith(b"\n"):
                        pass
                    problems.add(
                        "malformed_index_row",
                        f"{INDEX_NAME} line {line_no}: longer than {MAX_INDEX_LINE_BYTES} bytes; skipped",
                    )
                    continue
                try:
                    line = raw.decode("utf-8")
                except UnicodeDecodeError:
                    problems.add(
                        "malformed_index_row",
                        f"{INDEX_NAME} line {line_no}: not UTF-8 text {raw[:80]!r}; skipped",
                    )
                    continue
                row = _parse_row(line)
                if row is None:
                    problems.add(
                        "malformed_index_row",
                        f"{INDEX_NAME} line {line_no}: malformed row {line.strip()[:200]!r}; skipped",
                    )
                    continue
                outside = self.guard.problem(row.color_file) or self.guard.problem(row.depth_file)
                if outside:
                    problems.add(
                        "path_outside_session",
                        f"{INDEX_NAME} line {line_no}: frame {row.index}: {outside}; refused",
                    )
                    continue
                if row.index in seen:
                    problems.add(
                        "duplicate_index",
                        f"{INDEX_NAME} line {line_no}: frame {row.index} listed twice; skipped",
                    )
                    continue
                if last_host is not None and row.host_t_ns <= last_host:
                    problems.add(
                        "non_monotonic_timestamp",
                        f"{INDEX_NAME} line {line_no}: frame {row.index} host_t_ns {row.host_t_ns} "
                        f"is not after {last_host}; skipped",
                    )
                    continue
                seen.add(row.index)
                last_host = row.host_t_ns
                yield row

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Yield frames (RGB color, uint16 depth) with index in [start, stop)."""
        for row in self.index_rows():
            if row.index < start:
                continue
            if stop is not None and row.index >= stop:
                break
            frame = self.load_frame(row)
            if frame is not None:
                yield frame

    __iter__ = frames

    def load_frame(self, row: IndexRow) -> Frame | None:
        """Decode one frame's images; None (and a counted problem) if either is unusable."""
        images = read_rgbd(
            self.root,
            row.color_file,
            row.depth_file,
            color_hw=self.frame_hw,
            depth_hw=self.depth_hw,
            guard=self.guard,
        )
        if isinstance(images, FrameFault):
            self.problems.add(images.kind, f"frame {row.index}: {images}; skipped")
            return None
        color, depth = images
        return Frame(
            index=row.index,
            t_ns=row.host_t_ns,
            color=color,
            depth=depth,
            device_t_ns=row.device_t_ns,
        )

    def check_files(self, row: IndexRow) -> str | None:
        """Cheap check without decoding: both files exist, are non-empty and not cut short."""
        for name in (row.color_file, row.depth_file):
            path = self.root / name
            why = self.guard.problem(name) or check_regular(path, name)
            if why:
                return why
            try:
                size = path.stat().st_size
                with open(path, "rb") as f:
                    head = f.read(8)
                    f.seek(max(0, size - 12))
                    tail = f.read(12)
            except OSError:
                return f"{name} missing"
            if size < 20 or not _complete_parts(head, tail):
                return f"{name} empty or cut short"
        return None

    def can_messages(self) -> Iterator[can.Message]:
        """CAN messages of ``can.blf`` in file order (none if the session has no CAN log)."""
        self.can_result.count = 0
        outside = self.guard.problem(CAN_LOG_NAME)
        if outside:
            self.problems.add("path_outside_session", f"{outside}; no CAN messages read")
            return
        last = None
        for i, msg in enumerate(read_blf(self.can_path, self.can_result)):
            if last is not None and msg.timestamp < last:
                self._time_backwards(i, msg.timestamp, last)
            last = msg.timestamp
            yield msg

    def can_frames(self) -> RawFrames:
        """What :meth:`can_messages` yields, as arrays: the whole log, read a container at
        a time without python-can Message objects, the same counts and problems."""
        self.can_result.count = 0
        outside = self.guard.problem(CAN_LOG_NAME)
        if outside:
            self.problems.add("path_outside_session", f"{outside}; no CAN messages read")
            return RawFrames.joined([])
        parts, seen = [], 0
        for part in read_blf(self.can_path, self.can_result, arrays=True):
            # each message before the one ahead of it, counted as the batch streams past (so
            # among the other problems where can_messages puts it), in its words
            t = np.concatenate([parts[-1].t_s[-1:], part.t_s]) if parts else part.t_s
            first = seen - (len(t) - len(part))
            for k in np.flatnonzero(t[1:] < t[:-1]).tolist():
                self._time_backwards(first + k + 1, float(t[k + 1]), float(t[k]))
            seen += len(part)
            if len(part):
                parts.append(part)
        return RawFrames.joined(parts)

    def _time_backwards(self, i: int, t_s: float, before_s: float) -> None:
        self.problems.add(
            "can_time_backwards",
            f"{CAN_LOG_NAME} message {i}: timestamp {t_s:.6f} s is before {before_s:.6f} s; "
            "decoded in time order",
        )

    def timestamps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, device_t_ns, host_t_ns) int64 arrays of the valid index rows."""
        scratch = Problems()  # problems are reported by frames(); don't count twice
        rows = [(r.index, r.device_t_ns, r.host_t_ns) for r in self.index_rows(scratch)]
        arr = np.array(rows, dtype=np.int64).reshape(-1, 3)
        return arr[:, 0], arr[:, 1], arr[:, 2]


class FrameFault(str):
    """Why a frame's images are unusable; ``kind`` is the problem it is counted as."""

    kind: str

    def __new__(cls, message: str, kind: str = "corrupt_frame") -> FrameFault:
        fault = super().__new__(cls, message)
        fault.kind = kind
        return fault


def read_rgbd(
    root: Path,
    color_file: str,
    depth_file: str,
    *,
    color_hw: tuple[int, int] | None = None,
    depth_hw: tuple[int, int] | None = None,
    guard: PathGuard | None = None,
) -> tuple[np.ndarray, np.ndarray] | FrameFault:
    """(RGB uint8, 16-bit depth) of one frame's two files, or why they are unusable.

    Both files must lie inside ``root`` and be PNG or JPEG whose headers declare
    ``color_hw`` and ``depth_hw`` (height, width; depth defaults to the color's size),
    checked before anything is decoded.
    """
    guard = guard or PathGuard(root)
    color_buf = _read_image(root, color_file, color_hw, guard)
    if isinstance(color_buf, FrameFault):
        return color_buf
    depth_buf = _read_image(root, depth_file, depth_hw or color_buf[1], guard)
    if isinstance(depth_buf, FrameFault):
        return depth_buf
    # RGB straight from the decoder: no BGR image and conversion pass (OpenCV would run that
    # pass on its thread pool, whose spinning workers take CPU from the stage's own threads)
    color = cv2.imdecode(color_buf[0], cv2.IMREAD_COLOR_RGB)
    depth = cv2.imdecode(depth_buf[0], cv2.IMREAD_UNCHANGED)
    if color is None:
        return FrameFault(f"color file {color_file} missing or corrupt")
    if depth is None:
        return FrameFault(f"depth file {depth_file} missing or corrupt")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        return FrameFault(
            f"depth file {depth_file} is {depth.dtype} {depth.shape}, not 16-bit single channel"
        )
    if depth.shape != depth_buf[1] or color.shape[:2] != color_buf[1]:  # header lied
        return FrameFault(f"{color_file} / {depth_file} decode to another size than declared")
    return color, depth


def _read_image(
    root: Path, name: str, expected_hw: tuple[int, int] | None, guard: PathGuard
) -> tuple[np.ndarray, tuple[int, int]] | FrameFault:
    """The encoded bytes of one image and its (height, width), read only when both the
    path and the header are acceptable."""
    outside = guard.problem(name)
    if outside:
        return FrameFault(outside, "path_outside_session")
    if expected_hw is None:
        limit = MAX_UNKNOWN_IMAGE_BYTES
    else:
        limit = 8 * expected_hw[0] * expected_hw[1] + (1 << 20)  # 16-bit RGBA, no compression
    try:
        data = read_bounded(root / name, limit, "image")
    except FileNotFoundError:
        return FrameFault(f"{name} missing")
    except (OSError, ValueError) as err:
        return FrameFault(f"{name}: {err}")
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0 or not _complete(buf):
        return FrameFault(f"{name} empty or cut short")
    size = image_size(data)
    if size is None:
        return FrameFault(f"{name} is not a readable PNG or JPEG")
    hw = (size[1], size[0])
    if expected_hw is not None and hw != tuple(expected_hw):
        return FrameFault(
            f"{name} is {hw[1]}x{hw[0]}, the manifest says {expected_hw[1]}x{expected_hw[0]}",
            "wrong_frame_size",
        )
    if hw[0] * hw[1] > MAX_IMAGE_PIXELS or 0 in hw:
        return FrameFault(f"{name} declares {hw[1]}x{hw[0]} pixels; refused")
    return buf, hw


def _parse_row(line: str) -> IndexRow | None:
    parts = line.rstrip("\r\n").split(",")
    if len(parts) != len(INDEX_COLUMNS) or not parts[3] or not parts[4]:
        return None
    try:
        index, device, host = int(parts[0]), int(parts[1]), int(parts[2])
    except ValueError:
        return None
    if not (
        0 <= index <= INT64_MAX and INT64_MIN <= device <= INT64_MAX and 0 <= host <= INT64_MAX
    ):
        return None  # does not fit the int64 the pipeline computes in
    return IndexRow(index, device, host, parts[3], parts[4])


def _complete(buf: np.ndarray) -> bool:
    """A cut JPEG still decodes (grey bottom rows), so check the end-of-image markers."""
    return _complete_parts(buf[:8].tobytes(), buf[-12:].tobytes())


def _complete_parts(head: bytes, tail: bytes) -> bool:
    if head.startswith(b"\xff\xd8"):
        return tail.endswith(b"\xff\xd9")
    if head.startswith(b"\x89PNG"):
        return tail[4:8] == b"IEND"
    return True
