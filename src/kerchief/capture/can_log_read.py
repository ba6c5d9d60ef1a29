"""CAN logs read back: damage-tolerant iteration over a BLF or text log, and a log imported
into a session's ``can.blf``. A damaged container, line or message is skipped and counted in
:class:`CanReadResult`'s problems; a file that cannot be a log at all raises DataError."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from kerchief.capture.can_readers import (
    TEXT_READERS,
    BoundedBLFReader,
    check_blf_header,
    iter_text_log,
)
from kerchief.capture.problems import Problems
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.safe_io import escaped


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
