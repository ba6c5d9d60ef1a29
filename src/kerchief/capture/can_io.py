"""CAN traffic to files: a crash-tolerant BLF writer and live capture (reading logs back and
importing them: :mod:`kerchief.capture.can_log_read`).

python-can's BLF writer keeps up to 128 kB of messages in memory before it writes a
compressed container; a SIGKILL loses all of that. :class:`CanLogWriter` writes a
container at least every ``flush_interval_s`` so a crash loses at most that much.
A truncated BLF reads back as a clean prefix, so the file stays usable.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
from can.util import channel2int

from kerchief.errors import ConfigError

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
