"""CAN traffic to and from files: a crash-tolerant BLF writer, live capture, log import.

python-can's BLF writer keeps up to 128 kB of messages in memory before it writes a
compressed container; a SIGKILL loses all of that. :class:`CanLogWriter` writes a
container at least every ``flush_interval_s`` so a crash loses at most that much.
A truncated BLF reads back as a clean prefix, so the file stays usable.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.util import channel2int

from kerchief.capture.can_readers import (
    TEXT_READERS,
    BoundedBLFReader,
    check_blf_header,
    iter_text_log,
)
from kerchief.capture.problems import Problems
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.safe_io import escaped

CAN_LOG_NAME = "can.blf"
DEFAULT_FLUSH_INTERVAL_S = 0.5


class CanLogWriter:
    """BLF writer that is flushed to the OS at least every ``flush_interval_s`` seconds.

    ``clock`` decides what "every interval" means: wall time by default; the twin passes
    its simulated host clock so a faster-than-real-time recording flushes just as often
    per second of recorded traffic.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        compression_level: int = 1,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.BLFWriter(self.path, compression_level=compression_level)
        # the header on disk at once: a crash before the first container still leaves a
        # valid (empty) BLF, not a 0-byte file
        self._writer.file.flush()
        self._interval_s = flush_interval_s
        self._last_flush_s = time.monotonic()
        self._lock = threading.Lock()
        self.count = 0

    def write(self, msg: can.Message) -> None:
        """Append one message. A channel BLF cannot store (e.g. a virtual bus's name) is
        replaced, in ``msg`` itself, by None (the writer's default channel)."""
        ch = msg.channel
        if ch is not None and not (isinstance(ch, int) and 0 <= ch < 65535):
            n = channel2int(ch)
            if n is None or not 0 <= n < 65535:
                msg.channel = None
        with self._lock:
            self._writer.on_message_received(msg)
            self.count += 1
            now = time.monotonic()
            if now - self._last_flush_s >= self._interval_s:
                self._flush_locked()
                self._last_flush_s = now

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        # BLFWriter has no public flush; _flush writes the buffered container. Its file
        # header (start time, counts) is normally written only by stop(): without it a
        # file cut by a crash reads back with timestamps relative to 0. So the header is
        # rewritten in place at every flush as well.
        w = self._writer
        w._flush()
        if w.start_timestamp is not None and w.file.seekable():
            end = w.file.tell()
            w.file.seek(0)
            w._write_header(end)
            w.file.seek(end)
        w.file.flush()

    def close(self) -> None:
        with self._lock:
            self._writer.stop()

    def __enter__(self) -> CanLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def parse_interface(spec: str) -> tuple[str, str]:
    """``"socketcan:can0"`` -> ("socketcan", "can0"); the channel may itself contain colons."""
    if ":" not in spec:
        raise ConfigError(
            f"CAN interface {spec!r} must be INTERFACE:CHANNEL, e.g. socketcan:can0, "
            "virtual:wrist, udp_multicast:239.74.163.2"
        )
    interface, channel = spec.split(":", 1)
    if not interface or not channel:
        raise ConfigError(f"CAN interface {spec!r} needs both an interface and a channel")
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ConfigError(f"unknown python-can interface {interface!r} (known: {known})")
    return interface, channel


def open_bus(spec: str, **kwargs) -> can.BusABC:
    interface, channel = parse_interface(spec)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError) as err:
        raise ConfigError(f"cannot open CAN bus {spec!r}: {err}") from None


class BusReader:
    """The one bus-reader thread (python-can's Notifier, for one consumer): receives from
    ``bus`` and hands the messages to ``on_batch`` and/or ``writer`` (a
    :class:`CanLogWriter`, flushed while the bus is quiet, so the on-disk log stays at most
    one interval behind). A bus error ends reading, not the caller: it is kept in ``error``.

    ``on_batch`` takes everything received within ``batch_s`` of a batch's first
    message (at most ``max_batch`` of them) in one call: a consumer with a fixed cost per
    call (the timeline's column decode, ~0.5 ms) then pays it ~1/``batch_s`` times a second,
    not once per message (an ODrive bus carries ~2 000 a second)."""

    def __init__(
        self,
        bus: can.BusABC,
        writer: CanLogWriter | None = None,
        on_end: Callable[[], None] | None = None,
        name: str = "kerchief-can-reader",
        on_batch: Callable[[list[can.Message]], None] | None = None,
        batch_s: float = 0.005,
        max_batch: int = 256,
    ) -> None:
        self.bus = bus
        self.writer = writer
        self.on_batch = on_batch
        self.batch_s = batch_s
        self.max_batch = max_batch
        self.on_end = on_end  # called once when reading ends (stopped or the bus failed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.error: str | None = None

    def start(self) -> BusReader:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    msg = self.bus.recv(timeout=0.05)
                except can.CanError as err:
                    self.error = str(err)
                    return
                if msg is None:
                    if self.writer is not None:
                        self.writer.flush()
                    continue
                batch = [msg] if self.on_batch is None else self._gather(msg)
                if self.writer is not None:
                    for m in batch:
                        self.writer.write(m)
                if self.on_batch is not None:
                    self.on_batch(batch)
        finally:
            if self.on_end is not None:
                self.on_end()

    def _gather(self, first: can.Message) -> list[can.Message]:
        """``first`` and what arrives within ``batch_s`` of it (a bus error after ``first``
        ends the batch; the next ``recv`` reports it)."""
        batch = [first]
        deadline = time.monotonic() + self.batch_s
        while len(batch) < self.max_batch and not self._stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                msg = self.bus.recv(timeout=left)
            except can.CanError:
                break
            if msg is None:
                break
            batch.append(msg)
        return batch

    @property
    def count(self) -> int:
        return 0 if self.writer is None else self.writer.count

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self.writer is not None:
            self.writer.flush()


@dataclass
class CanReadResult:
    count: int = 0
    first_t_s: float | None = None
    last_t_s: float | None = None
    problems: Problems = field(default_factory=Problems)
    duplicates: int = 0  # messages an --append found in the session's log already
    written: int = 0  # messages in the file written (the merged log with --append)


def open_log_reader(path: str | os.PathLike):
    """A python-can reader for a log kerchief has no damage-tolerant reader for (.mf4, .gz)."""
    path = Path(path)
    try:
        return can.LogReader(path)
    except ValueError as err:
        raise DataError(f"{path}: unsupported CAN log format: {err}") from None
    except Exception as err:  # a reader that cannot even start: the file is damaged
        raise DataError(f"{path.name}: unreadable CAN log ({type(err).__name__}: {err})") from None


def iter_log(path: str | os.PathLike, result: CanReadResult, *, arrays: bool = False):
    """Yield messages of a log; damaged parts are skipped and counted in ``result.problems``.

    A file that cannot be a log at all (missing, empty, not the format its name says)
    raises DataError before anything is yielded. ``arrays`` (BLF only): the same messages
    as :class:`~kerchief.control.bulk_decode.RawFrames`, a container at a time (no
    python-can Message objects: what decoding a whole log wants).
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: CAN log not found")
    if not path.is_file():
        raise DataError(f"{path}: not a regular file")
    suffix = path.suffix.lower()
    if arrays and suffix != ".blf":
        raise ConfigError(f"{path}: only a BLF log is read as arrays")
    if suffix == ".blf":
        check_blf_header(path)
        _check_blf_size(path, result)
        reader = BoundedBLFReader(path)
        messages = _iter_reader(reader, path, result, reader.frames() if arrays else None)
    elif suffix in TEXT_READERS:
        kwargs = {"relative_timestamp": False} if suffix == ".asc" else {}
        messages = iter_text_log(path, result.problems.add, **kwargs)
    else:
        messages = _iter_reader(open_log_reader(path), path, result)
    for msg in messages:
        if arrays:  # a batch of frames
            if len(msg):
                result.count += len(msg)
                if result.first_t_s is None:
                    result.first_t_s = float(msg.t_s[0])
                result.last_t_s = float(msg.t_s[-1])
            yield msg
            continue
        result.count += 1
        if result.first_t_s is None:
            result.first_t_s = msg.timestamp
        result.last_t_s = msg.timestamp
        yield msg


def _iter_reader(reader, path: Path, result: CanReadResult, items=None):
    """A python-can reader's messages (or ``items``, what it yields otherwise); an error
    ends them with a counted problem."""
    try:
        it = iter(reader if items is None else items)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as err:  # every reader has its own parse errors
                result.problems.add(
                    "can_log_corrupt",
                    f"{path.name}: unreadable after message {result.count} ({type(err).__name__}: {err}); rest skipped",
                )
                break
            yield msg
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()


def _check_blf_size(path: Path, result: CanReadResult) -> None:
    """A BLF header records the file size; a shorter file was cut (the reader itself
    often just stops early without an error)."""
    from can.io.blf import FILE_HEADER_STRUCT

    with open(path, "rb") as f:
        head = f.read(FILE_HEADER_STRUCT.size)
    declared = FILE_HEADER_STRUCT.unpack_from(head)[10]
    actual = path.stat().st_size
    if actual < declared:
        result.problems.add(
            "can_log_truncated",
            f"{path.name}: {actual} bytes but its header says {declared}; the end is missing",
        )


def _describe_problems(problems: Problems) -> str:
    return ", ".join(f"{n} {kind.replace('_', ' ')}" for kind, n in sorted(problems.counts.items()))


def import_can_log(
    log_path: str | os.PathLike,
    blf_path: str | os.PathLike,
    *,
    replace: bool = False,
    append: bool = False,
) -> CanReadResult:
    """Copy any python-can log into a BLF file (written atomically) and count its messages.

    An existing ``blf_path`` holding messages is never replaced silently: it is refused
    (DataError, the old file untouched) unless ``replace`` (any log with at least one
    message replaces it) or ``append`` (both merged by time; a message in both, same time,
    id and data, is kept once and counted in ``result.duplicates``). An empty result never
    replaces anything.
    """
    from kerchief.fileio.atomic import atomic_path

    if replace and append:
        raise ConfigError("--replace and --append exclude each other: choose one")
    log_path, blf_path = Path(log_path), Path(blf_path)
    shown = escaped(str(log_path))
    had = _has_messages(blf_path)
    if had and not (replace or append):
        raise DataError(
            f"{escaped(str(blf_path))} already holds a CAN log; pass --replace to replace it "
            "or --append to merge the two by time (it is left as it was)"
        )
    result = CanReadResult()
    with atomic_path(blf_path) as tmp:
        writer = can.BLFWriter(tmp, compression_level=1)
        try:
            messages = iter_log(log_path, result)
            if append and had:
                messages = _merged(read_blf(blf_path, CanReadResult()), messages, result)
            for msg in messages:
                writer.on_message_received(msg)
                result.written += 1
        finally:
            writer.stop()
        kept = f"; {blf_path.name} left as it was" if blf_path.exists() else ""
        if result.count == 0:
            why = f" ({_describe_problems(result.problems)})" if result.problems else ""
            raise DataError(f"{shown}: no CAN messages could be read{why}{kept}")
    return result


def _merged(old: Iterator[can.Message], new: Iterator[can.Message], result: CanReadResult):
    """``old`` and ``new`` in time order; a message of ``new`` equal to one of ``old`` (time,
    id, data) is dropped and counted in ``result.duplicates``."""
    kept = list(old)
    seen = {_key(m) for m in kept}
    for msg in new:
        if _key(msg) in seen:
            result.duplicates += 1
            continue
        kept.append(msg)
    kept.sort(key=lambda m: m.timestamp)  # stable: equal times keep their order
    yield from kept


def _key(msg: can.Message) -> tuple:
    return (round(msg.timestamp, 6), msg.arbitration_id, msg.is_extended_id, bytes(msg.data))


def _has_messages(blf_path: Path) -> bool:
    """Whether ``blf_path`` is a log worth keeping: it exists and yields a message."""
    if not blf_path.exists():
        return False
    result = CanReadResult()
    return next(read_blf(blf_path, result), None) is not None


def read_blf(path: str | os.PathLike, result: CanReadResult | None = None, *, arrays: bool = False):
    """Stream messages of a session's BLF file (absent file -> nothing). A file that is no
    readable BLF at all (empty after a crash, random) is a counted problem, not an error:
    the session still opens, without CAN messages. ``arrays``: as :func:`iter_log`."""
    result = result if result is not None else CanReadResult()
    if not Path(path).exists():
        return
    try:
        messages = iter_log(path, result, arrays=arrays)
        first = next(messages, None)
    except (DataError, OSError) as err:  # OSError: no read permission, an I/O error
        why = err if isinstance(err, DataError) else f"{Path(path).name}: {err.strerror or err}"
        result.problems.add("can_log_unreadable", f"{why}; no CAN messages read")
        return
    if first is None:
        return
    yield first
    try:
        yield from messages
    except OSError as err:  # an I/O error further in: what was read stays
        result.problems.add(
            "can_log_unreadable", f"{Path(path).name}: {err.strerror or err}; rest not read"
        )
