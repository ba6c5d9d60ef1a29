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

from kerchief.capture.can_io import CAN_LOG_NAME, CanReadResult, read_blf
from kerchief.capture.manifest import SessionManifest, read_manifest
from kerchief.capture.problems import Problems
from kerchief.capture.session_writer import DERIVED_DIR, INDEX_COLUMNS, INDEX_NAME, TRUTH_DIR
from kerchief.errors import SessionError
from kerchief.types import Frame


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
        self.manifest: SessionManifest = read_manifest(self.root)
        if not (self.root / INDEX_NAME).exists():
            raise SessionError(f"{self.root}: no {INDEX_NAME} (frame index) in the session")
        self.problems = Problems()
        self.can_result = CanReadResult(problems=self.problems)

    @property
    def derived_dir(self) -> Path:
        return self.root / DERIVED_DIR

    @property
    def truth_dir(self) -> Path:
        return self.root / TRUTH_DIR

    @property
    def can_path(self) -> Path:
        return self.root / CAN_LOG_NAME

    def index_rows(self, problems: Problems | None = None) -> Iterator[IndexRow]:
        """Valid index rows in order; malformed and non-monotonic rows are skipped, counted."""
        problems = self.problems if problems is None else problems
        last_host = None
        seen: set[int] = set()
        with open(self.root / INDEX_NAME, encoding="utf-8", newline="") as f:
            header = f.readline().rstrip("\r\n").split(",")
            if tuple(header) != INDEX_COLUMNS:
                raise SessionError(
                    f"{self.root / INDEX_NAME}: header {header} is not {list(INDEX_COLUMNS)}"
                )
            for line_no, line in enumerate(f, start=2):
                if not line.endswith("\n"):
                    problems.add(
                        "truncated_index",
                        f"{INDEX_NAME} line {line_no}: truncated last row {line!r}; skipped",
                    )
                    break
                row = _parse_row(line)
                if row is None:
                    problems.add(
                        "malformed_index_row",
                        f"{INDEX_NAME} line {line_no}: malformed row {line.strip()!r}; skipped",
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
        images = read_rgbd(self.root, row.color_file, row.depth_file)
        if isinstance(images, str):
            self.problems.add("corrupt_frame", f"frame {row.index}: {images}; skipped")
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
        yield from read_blf(self.can_path, self.can_result)

    def timestamps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, device_t_ns, host_t_ns) int64 arrays of the valid index rows."""
        scratch = Problems()  # problems are reported by frames(); don't count twice
        rows = [(r.index, r.device_t_ns, r.host_t_ns) for r in self.index_rows(scratch)]
        arr = np.array(rows, dtype=np.int64).reshape(-1, 3)
        return arr[:, 0], arr[:, 1], arr[:, 2]


def read_rgbd(root: Path, color_file: str, depth_file: str) -> tuple[np.ndarray, np.ndarray] | str:
    """(RGB uint8, 16-bit depth) of one frame's two files, or why they are unusable."""
    color = _imread(root / color_file, cv2.IMREAD_COLOR)
    depth = _imread(root / depth_file, cv2.IMREAD_UNCHANGED)
    if color is None:
        return f"color file {color_file} missing or corrupt"
    if depth is None:
        return f"depth file {depth_file} missing or corrupt"
    if depth.dtype != np.uint16 or depth.ndim != 2:
        return f"depth file {depth_file} is {depth.dtype} {depth.shape}, not 16-bit single channel"
    if depth.shape != color.shape[:2]:
        return f"depth {depth.shape} and color {color.shape[:2]} sizes differ"
    return cv2.cvtColor(color, cv2.COLOR_BGR2RGB), depth


def _parse_row(line: str) -> IndexRow | None:
    parts = line.rstrip("\r\n").split(",")
    if len(parts) != len(INDEX_COLUMNS) or not parts[3] or not parts[4]:
        return None
    try:
        return IndexRow(int(parts[0]), int(parts[1]), int(parts[2]), parts[3], parts[4])
    except ValueError:
        return None


def _imread(path: Path, flags: int) -> np.ndarray | None:
    # np.fromfile + imdecode: a missing or truncated file gives None, never an exception.
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError:
        return None
    if buf.size == 0 or not _complete(buf):
        return None
    return cv2.imdecode(buf, flags)


def _complete(buf: np.ndarray) -> bool:
    """A cut JPEG still decodes (grey bottom rows), so check the end-of-image markers."""
    return _complete_parts(buf[:8].tobytes(), buf[-12:].tobytes())


def _complete_parts(head: bytes, tail: bytes) -> bool:
    if head.startswith(b"\xff\xd8"):
        return tail.endswith(b"\xff\xd9")
    if head.startswith(b"\x89PNG"):
        return tail[4:8] == b"IEND"
    return True
