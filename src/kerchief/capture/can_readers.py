"""CAN log readers that survive damage: a bad line or object is skipped and counted.

python-can's readers are generators over a whole file: one unparsable line ends them, a
random file raises from the constructor, and a BLF container is inflated without a bound.
Here text logs (ASC, TRC, canutils .log, python-can CSV) are fed to python-can's parser
line by line: a line that is not text, is too long or does not parse is counted as
garbage and the reader is restarted after it (with the header lines replayed, so the
base, start time and columns stay known). A message whose data bytes differ from its DLC
is a counted damaged message, never padded. BLF object and container sizes are capped,
so a few kilobytes cannot inflate to gigabytes.
"""

from __future__ import annotations

import contextlib
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

import can
import numpy as np
from can.io import blf

from kerchief.control.bulk_decode import RawFrames
from kerchief.errors import DataError

MAX_LINE_BYTES = 64 * 1024
MAX_HEADER_LINES = 1000  # lines kept for a restart until the first message shows up
# python-can writes 128 KiB containers and Vector's tools similar; 16 MiB is far beyond both.
MAX_BLF_CONTAINER_BYTES = 16 * 1024 * 1024
MAX_BLF_OBJECT_BYTES = MAX_BLF_CONTAINER_BYTES
MAX_BLF_HEADER_BYTES = 64 * 1024
TEXT_READERS: dict[str, type] = {
    ".asc": can.ASCReader,
    ".trc": can.TRCReader,
    ".log": can.CanutilsLogReader,
    ".csv": can.CSVReader,
}
# on_problem(kind, message)
ProblemSink = Callable[[str, str], None]


def _as_text(raw: bytes) -> str | None:
    """A log line as text; None for bytes no text log holds (binary, control characters)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # ASC headers from German CANoe: "Mär", "Dez"
    if any(ord(c) < 32 and c not in "\t\r\n" for c in text) or "\x7f" in text:
        return None
    if any(0x80 <= ord(c) < 0xA0 for c in text):  # C1 controls: not text either
        return None
    return text


class _Lines:
    """The line iterator a python-can text reader reads; keeps what a restart needs."""

    def __init__(self, f: BinaryIO, name: str, on_problem: ProblemSink) -> None:
        self._f = f
        self._name = name
        self._on_problem = on_problem
        self.line_no = 0
        self.replay: list[str] = []  # lines to hand out again before reading on
        self.consumed: list[str] = []  # lines read so far, until the header is known
        self.keep_consumed = True
        self.last_complete = True  # whether the last line handed out ended in a newline
        self.replaying = False

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        if self.replay:
            self.replaying = True
            return self.replay.pop(0)
        self.replaying = False
        while True:
            raw = self._f.readline(MAX_LINE_BYTES)
            if not raw:
                raise StopIteration
            self.line_no += 1
            if len(raw) == MAX_LINE_BYTES and not raw.endswith(b"\n"):
                while (more := self._f.readline(MAX_LINE_BYTES)) and not more.endswith(b"\n"):
                    pass
                self.garbage("longer than 64 KiB")
                continue
            text = _as_text(raw)
            if text is None:
                self.garbage("not text")
                continue
            self.last_complete = raw.endswith(b"\n")
            if self.keep_consumed and len(self.consumed) < MAX_HEADER_LINES:
                self.consumed.append(text)
            return text

    def header_before_current(self) -> list[str]:
        """The kept lines without the one handed out last (unless that one was not kept)."""
        if len(self.consumed) >= MAX_HEADER_LINES:
            return list(self.consumed)
        return self.consumed[:-1]

    def garbage(self, why: str) -> None:
        self._on_problem("can_log_garbage", f"{self._name} line {self.line_no}: {why}; skipped")

    def close(self) -> None:  # python-can's stop() closes its file; ours is closed by the caller
        pass


def iter_text_log(path: Path, on_problem: ProblemSink, **reader_kwargs) -> Iterator[can.Message]:
    """Messages of a text log, skipping (and reporting) garbage lines and damaged messages."""
    cls = TEXT_READERS[path.suffix.lower()]
    with open(path, "rb") as f:
        lines = _Lines(f, path.name, on_problem)
        header: list[str] | None = None  # the lines before the first message
        handled = -1
        while True:
            reader = cls(lines, **reader_kwargs)
            start_line = lines.line_no
            try:
                for msg in reader:
                    if header is None:
                        header = lines.header_before_current()
                        lines.keep_consumed = False
                        lines.consumed = []
                    handled = lines.line_no  # this line gave a message or a problem
                    if _damaged(msg):
                        kind = (
                            "can_log_truncated"
                            if not lines.last_complete
                            else "can_message_damaged"
                        )
                        on_problem(
                            kind,
                            f"{path.name} line {lines.line_no}: {len(msg.data)} data bytes but "
                            f"DLC {msg.dlc}; message skipped",
                        )
                        continue
                    yield msg
                if not lines.last_complete and handled != lines.line_no:
                    # a last line without line end that gave nothing: python-can's readers
                    # pass over a line cut mid-way, which is damage, not an ignorable line
                    on_problem(
                        "can_log_truncated",
                        f"{path.name} line {lines.line_no}: the last line has no line end "
                        "(the file was cut); what it held may be lost",
                    )
                return
            except Exception as err:  # each python-can reader has its own parse errors
                if lines.replaying or lines.line_no == start_line:
                    on_problem(
                        "can_log_unreadable",
                        f"{path.name}: cannot read on after line {lines.line_no} "
                        f"({type(err).__name__}: {err}); rest skipped",
                    )
                    return
                if not lines.last_complete:
                    on_problem(
                        "can_log_truncated",
                        f"{path.name} line {lines.line_no}: cut short; skipped",
                    )
                    return
                lines.garbage(f"unparsable ({type(err).__name__}: {err})")
                if header is None:
                    header_now = lines.header_before_current()
                    lines.consumed = list(header_now)
                else:
                    header_now = header
                lines.replay = list(header_now)


def _damaged(msg: can.Message) -> bool:
    """Data bytes that differ from the DLC: a cut or hand-edited line, not a real frame."""
    if msg.is_remote_frame or msg.is_error_frame:
        return False
    return len(msg.data) != msg.dlc


def check_blf_header(path: Path) -> None:
    """Raise DataError when ``path`` cannot be a BLF file (empty, short, wrong signature)."""
    size = path.stat().st_size
    hs = blf.FILE_HEADER_STRUCT.size
    if size == 0:
        raise DataError(f"{path.name}: empty (0 bytes; cut before its first write?)")
    with open(path, "rb") as f:
        head = f.read(hs)
    if len(head) < hs:
        raise DataError(f"{path.name}: {size} bytes, shorter than a BLF file header ({hs})")
    if not head.startswith(b"LOGG"):
        raise DataError(f"{path.name}: not a BLF file (no LOGG signature)")
    header_size = blf.FILE_HEADER_STRUCT.unpack_from(head)[1]
    if not hs <= header_size <= MAX_BLF_HEADER_BYTES:
        raise DataError(f"{path.name}: BLF header declares {header_size} bytes; damaged")


class BoundedBLFReader(can.BLFReader):
    """python-can's BLF reader with object, container and inflated sizes capped;
    :meth:`frames` reads the same messages as arrays, a container at a time."""

    def __iter__(self) -> Iterator[can.Message]:
        for inflated in self._containers():
            yield from self._parse_container(inflated)
        self.stop()

    def frames(self) -> Iterator[RawFrames]:
        """What iterating gives, as :class:`RawFrames` per container (the frames the
        messages before an error held come out before it is raised). A container of
        classic CAN messages is read straight into arrays; any other python-can reads."""
        for inflated in self._containers():
            data = self._joined(inflated, check=False)
            fast = _classic_frames(data, self.start_timestamp)  # sizes checked there
            if fast is not None:
                frames, self._pos = fast
                self._tail = data[self._pos :]
                yield frames
                continue
            got: list[can.Message] = []
            try:
                got.extend(self._parse_joined(data))
            except Exception:
                yield RawFrames.of(got)
                raise
            yield RawFrames.of(got)
        self.stop()

    def _containers(self) -> Iterator[bytes]:
        """The inflated data of each log container, in file order."""
        base = blf.OBJ_HEADER_BASE_STRUCT
        while True:
            offset = self.file.tell()
            data = self.file.read(base.size)
            if not data:
                break
            if len(data) < base.size:
                raise blf.BLFParseError(f"file ends inside an object header at byte {offset}")
            signature, _, _, obj_size, obj_type = base.unpack(data)
            if signature != b"LOBJ":
                raise blf.BLFParseError(f"no object at byte {offset}")
            if not base.size <= obj_size <= MAX_BLF_OBJECT_BYTES:
                raise blf.BLFParseError(f"object at byte {offset} declares {obj_size} bytes")
            obj_data = self.file.read(obj_size - base.size)
            self.file.read(obj_size % 4)  # padding
            if obj_type != blf.LOG_CONTAINER:
                continue
            if len(obj_data) < blf.LOG_CONTAINER_STRUCT.size:
                raise blf.BLFParseError(f"container at byte {offset} is cut short")
            method, _ = blf.LOG_CONTAINER_STRUCT.unpack_from(obj_data)
            payload = obj_data[blf.LOG_CONTAINER_STRUCT.size :]
            if method == blf.NO_COMPRESSION:
                yield payload
            elif method == blf.ZLIB_DEFLATE:
                z = zlib.decompressobj()
                inflated = z.decompress(payload, MAX_BLF_CONTAINER_BYTES)
                if z.unconsumed_tail:
                    raise blf.BLFParseError(
                        f"container at byte {offset} inflates beyond "
                        f"{MAX_BLF_CONTAINER_BYTES >> 20} MiB"
                    )
                yield inflated
            # else: unknown compression: python-can skips it too

    def _joined(self, data: bytes, check: bool = True) -> bytes:
        """A container's data after what the last one left (an object spanning both);
        ``check``: its objects' sizes checked (:func:`_classic_frames` checks them itself)."""
        if self._tail:
            data = b"".join((self._tail, data))
        if len(data) > 2 * MAX_BLF_CONTAINER_BYTES:
            raise blf.BLFParseError("an object spans more than two containers")
        if check:
            _check_objects(data)
        return data

    def _parse_container(self, data: bytes) -> Iterator[can.Message]:
        yield from self._parse_joined(self._joined(data))

    def _parse_joined(self, data: bytes) -> Iterator[can.Message]:
        """python-can's messages of joined, checked container data; what is left of the
        last object waits for the next container."""
        with contextlib.suppress(struct.error):  # the rest continues in the next container
            yield from self._parse_data(data)
        self._tail = data[self._pos :]


# a classic CAN message object with a version 1 header, as python-can reads it: the object
# header (16 bytes), the v1 header (flags, client, version, timestamp) and CAN_MSG_STRUCT
_CLASSIC = np.dtype([("lobj", "S4"), ("header_size", "<u2"), ("header_version", "<u2"),
                     ("size", "<u4"), ("type", "<u4"), ("time_flags", "<u4"),
                     ("client", "<u2"), ("object_version", "<u2"), ("time", "<u8"),
                     ("channel", "<u2"), ("flags", "u1"), ("dlc", "u1"), ("id", "<u4"),
                     ("data", "V8")])  # fmt: skip
_CLASSIC_TYPES = (blf.CAN_MESSAGE, blf.CAN_MESSAGE2)
_HEADER = np.dtype(_CLASSIC.descr[:5])  # the object header alone (16 bytes)


def _regular_run(data: bytes, buf: np.ndarray) -> np.ndarray:
    """Starts of the leading objects of a container that sit back to back with the first
    one's size, each a classic CAN message with a v1 header (checked in one pass): where
    python-can's walk would find them, since each begins with "LOBJ" where the last ends."""
    head = _CLASSIC.itemsize
    if len(data) < head or data[:4] != b"LOBJ":
        return np.zeros(0, np.int64)
    size = int(blf.OBJ_HEADER_BASE_STRUCT.unpack_from(data, 0)[3])
    if not head <= size <= MAX_BLF_OBJECT_BYTES:
        return np.zeros(0, np.int64)
    at = np.arange(len(data) // size, dtype=np.int64) * size
    obj = np.ascontiguousarray(buf[at[:, None] + np.arange(_HEADER.itemsize)])
    obj = obj.view(_HEADER).ravel()
    ok = (obj["lobj"] == b"LOBJ") & (obj["header_version"] == 1) & (obj["size"] == size)
    ok &= np.isin(obj["type"], _CLASSIC_TYPES)
    return at if ok.all() else at[: int(np.argmin(ok))]


def _classic_frames(data: bytes, start_timestamp: float) -> tuple[RawFrames, int] | None:
    """The frames of an inflated container holding only classic CAN messages with v1
    headers, as python-can's ``_parse_data`` reads them, and where the objects it reads
    end (the rest waits for the next container); None for anything else (python-can
    reads that container)."""
    header = blf.OBJ_HEADER_BASE_STRUCT
    buf = np.frombuffer(data, np.uint8)
    pos, end = 0, len(data)
    run = _regular_run(data, buf)  # the usual container: equal objects back to back
    starts: list[int] = run.tolist()
    if starts:
        pos = starts[-1] + int(header.unpack_from(data, starts[-1])[3])
    _check_objects(data, pos)  # the run's sizes are checked; python-can may read the rest
    while True:  # python-can's walk: the next "LOBJ" within 8 bytes, whole objects only
        at = data.find(b"LOBJ", pos, pos + 8)
        if at < 0:
            if pos + 8 > end:
                break
            return None  # python-can raises "could not find next object"
        if at + header.size > end:
            break
        _, _, version, size, kind = header.unpack_from(data, at)
        if at + size > end:
            break
        if kind not in _CLASSIC_TYPES or version != 1 or size < _CLASSIC.itemsize:
            return None
        starts.append(at)
        pos = at + size
    at = np.array(starts, dtype=np.int64)
    rows = (
        buf[at[:, None] + np.arange(_CLASSIC.itemsize)]
        if starts
        else np.zeros((0, _CLASSIC.itemsize), np.uint8)
    )
    obj = np.ascontiguousarray(rows).view(_CLASSIC).ravel()
    ticks = obj["time"]
    if np.any(ticks >= 1 << 53):  # beyond float64's integers: python-can's Decimal path
        return None
    # python-can: float(Decimal(ticks) * 1e-5 or 1e-9) + start: the exact product rounded,
    # which is IEEE's division of the (exact) float ticks by 1e5 or 1e9
    per_s = np.where(obj["time_flags"] == 1, 1e5, 1e9)
    t_s = ticks.astype(float) / per_s + start_timestamp
    dlc = obj["dlc"].astype(np.int64)
    n = np.minimum(dlc, 8)
    # data[:dlc] zero-padded: the bytes past the DLC cleared
    keep = np.where(n >= 8, ~np.uint64(0), (np.uint64(1) << (8 * n).astype(np.uint64)) - 1)
    word = obj["data"].copy().view("<u8").ravel() & keep
    ids = (obj["id"] & 0x1FFFFFFF).astype(np.int64)
    remote = (obj["flags"] & blf.REMOTE_FLAG) != 0
    return RawFrames(t_s, ids, dlc, n, remote, word), pos


def _check_objects(data: bytes, pos: int = 0) -> None:
    """Walk the objects of an inflated container (from ``pos``, where one starts): every
    size must move the reader on (python-can's loop spins forever on an object of size 0)."""
    base = blf.OBJ_HEADER_BASE_STRUCT
    while pos + base.size <= len(data):
        at = data.find(b"LOBJ", pos, pos + 8)
        if at < 0:
            return  # python-can reports "could not find next object" itself
        if at + base.size > len(data):
            return
        obj_size = base.unpack_from(data, at)[3]
        if not base.size <= obj_size <= MAX_BLF_OBJECT_BYTES:
            raise blf.BLFParseError(f"object declares {obj_size} bytes")
        pos = at + obj_size
