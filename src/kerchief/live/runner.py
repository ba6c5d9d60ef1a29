"""The real-time runner: source -> process -> log, with bounded queues between the stages.

Each stage runs in its own thread and hands over through a queue of ``queue_size`` items.
A full queue drops its *oldest* item (counted), so when processing or logging falls behind
the dashboard skips frames instead of showing an ever older past: latency stays bounded,
memory stays flat. Every logged record carries ``received_ns`` (monotonic clock, when the
source delivered the frame) and the running drop count, which the Rerun sink turns into
``metrics/latency_ms`` and ``metrics/dropped_frames/live``.
"""

from __future__ import annotations

import collections
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kerchief.errors import ConfigError
from kerchief.types import Frame, FrameRecord, Sink

_CLOSED = object()

# A stream transformer: frames in, records out (the lead's iter_frame_records is one).
ProcessStage = Callable[[Iterator[Frame]], Iterable[FrameRecord]]


class DropOldestQueue:
    """A bounded hand-over. With ``drop_oldest`` (real-time sources) ``put`` never blocks: it
    evicts the oldest item when full, and counts it. Without (a replay at full speed) ``put``
    waits for room: back-pressure, every item is handed on."""

    def __init__(self, size: int, drop_oldest: bool = True) -> None:
        if size < 1:
            raise ConfigError(f"queue size must be >= 1, got {size}")
        self._items: deque = deque()
        self._size = size
        self._drop_oldest = drop_oldest
        self._cond = threading.Condition()
        self._abandoned = False  # the consumer is gone: blocked producers return
        self.dropped = 0
        self.max_depth = 0

    def put(self, item: Any) -> None:
        with self._cond:
            if item is not _CLOSED and len(self._items) >= self._size:
                if self._drop_oldest:
                    self._items.popleft()
                    self.dropped += 1
                else:
                    while len(self._items) >= self._size and not self._abandoned:
                        self._cond.wait(0.1)
                    if self._abandoned:
                        return
            self._items.append(item)
            if item is not _CLOSED:
                self.max_depth = max(self.max_depth, len(self._items))
            self._cond.notify_all()

    def close(self) -> None:
        self.put(_CLOSED)

    def abandon(self) -> None:
        """The consumer stops reading: release producers waiting for room."""
        with self._cond:
            self._abandoned = True
            self._cond.notify_all()

    def get(self) -> Any:
        with self._cond:
            while not self._items:
                self._cond.wait()
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def __iter__(self) -> Iterator[Any]:
        while (item := self.get()) is not _CLOSED:
            yield item


@dataclass
class LiveStats:
    frames_in: int = 0
    frames_logged: int = 0
    dropped_before_process: int = 0
    dropped_before_log: int = 0
    max_queue_depth: int = 0
    # frames missing from the source's own index (the camera dropped them), apart from
    # the ones this runner dropped to keep up: each drop is counted once, where it happened
    camera_dropped: int = 0
    wall_s: float = 0.0
    latencies_ms: list[float] = field(default_factory=list)

    @property
    def dropped(self) -> int:
        return self.dropped_before_process + self.dropped_before_log

    def to_dict(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies_ms, dtype=float)
        half = len(lat) // 2

        def pct(a: np.ndarray, q: float) -> float:
            return float(np.percentile(a, q)) if a.size else float("nan")

        return {
            "frames_in": self.frames_in,
            "frames_logged": self.frames_logged,
            "dropped_frames": self.dropped,
            "camera_dropped_frames": self.camera_dropped,
            "dropped_before_process": self.dropped_before_process,
            "dropped_before_log": self.dropped_before_log,
            "max_queue_depth": self.max_queue_depth,
            "wall_s": self.wall_s,
            "latency_ms_p50": pct(lat, 50),
            "latency_ms_p95": pct(lat, 95),
            "latency_ms_max": float(lat.max()) if lat.size else float("nan"),
            # a growing backlog shows as later frames waiting longer than earlier ones
            "latency_ms_p95_first_half": pct(lat[:half], 95),
            "latency_ms_p95_second_half": pct(lat[half:], 95),
        }


JOIN_TIMEOUT_S = 60.0  # bounds a stop's wait on the stage threads (one record's work)


def run_live(
    frames: Iterable[Frame],
    process: ProcessStage,
    sink: Sink | None,
    *,
    queue_size: int = 2,
    on_record: Callable[[FrameRecord], None] | None = None,
    stop: threading.Event | None = None,
    drop_oldest: bool = True,
) -> LiveStats:
    """Run the three stages until the source ends (or ``stop`` is set); returns the stats.

    ``sink`` must already be open; it is written from the calling thread only.
    ``drop_oldest``: a real-time source drops the oldest frame when a stage falls behind
    (counted); False applies back-pressure instead, so every frame is processed.
    ``stop`` is only read: the runner ends its stage threads with its own event, so a
    caller that waits on ``stop`` afterwards (``live --serve --hold``) still waits.
    """
    stats = LiveStats()
    halt = threading.Event()  # the stage threads end when it or the caller's stop is set

    def stopping() -> bool:
        return halt.is_set() or (stop is not None and stop.is_set())

    q_frames = DropOldestQueue(queue_size, drop_oldest)
    q_records = DropOldestQueue(queue_size, drop_oldest)
    received: dict[int, int] = {}
    gaps: collections.deque[tuple[int, int]] = collections.deque()  # (index after, missing)
    camera_dropped = 0
    lock = threading.Lock()
    errors: list[BaseException] = []

    def source() -> None:
        previous: int | None = None
        try:
            for frame in frames:
                if stopping():
                    break
                with lock:
                    received[frame.index] = time.monotonic_ns()
                    if previous is not None and frame.index > previous + 1:
                        stats.camera_dropped += frame.index - previous - 1
                        gaps.append((frame.index, frame.index - previous - 1))
                previous = frame.index
                stats.frames_in += 1
                q_frames.put(frame)
        except BaseException as exc:  # re-raised in the caller's thread
            errors.append(exc)
        finally:
            q_frames.close()

    def worker() -> None:
        try:
            for record in process(iter(q_frames)):
                q_records.put(record)
                if stopping():
                    break
        except BaseException as exc:
            errors.append(exc)
            halt.set()
        finally:
            q_records.close()

    threads = [
        threading.Thread(target=source, name="kerchief-live-source", daemon=True),
        threading.Thread(target=worker, name="kerchief-live-process", daemon=True),
    ]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    try:
        for record in q_records:
            with lock:
                arrived = received.pop(record.frame.index, None)
                for old in [k for k in received if k < record.frame.index]:
                    del received[old]  # frames dropped on the way
            record.extras["dropped_frames"] = q_frames.dropped + q_records.dropped
            with lock:  # gaps up to this frame only: later frames may have arrived already
                while gaps and gaps[0][0] <= record.frame.index:
                    camera_dropped += gaps.popleft()[1]
            record.extras["camera_dropped_frames"] = camera_dropped
            if arrived is not None:
                record.extras["received_ns"] = arrived
            if sink is not None:
                sink.write(record)
            done = time.monotonic_ns()
            if arrived is not None:
                stats.latencies_ms.append((done - arrived) / 1e6)
            stats.frames_logged += 1
            if on_record is not None:
                on_record(record)
    finally:
        halt.set()
        q_frames.abandon()  # release a source waiting for room
        q_records.abandon()
        q_frames.close()  # unblock the worker if the log stage ended first
        # The worker ends after the record it is on; on a loaded machine that can take
        # seconds. A thread left running in native code (OpenCV, Numba) while the
        # interpreter shuts down can abort the process (SIGABRT, exit -6, instead of 130
        # after Ctrl-C/SIGTERM), so wait for it rather than a fixed few seconds.
        for t in threads:
            t.join(timeout=JOIN_TIMEOUT_S)
        stats.dropped_before_process = q_frames.dropped
        stats.dropped_before_log = q_records.dropped
        stats.max_queue_depth = max(q_frames.max_depth, q_records.max_depth)
        stats.wall_s = time.monotonic() - t0
    if errors:
        raise errors[0]
    return stats


def slowed(process: ProcessStage, delay_s: float) -> ProcessStage:
    """The same stage with ``delay_s`` of extra work per record (to test falling behind)."""

    def stage(frames: Iterator[Frame]) -> Iterator[FrameRecord]:
        for record in process(frames):
            time.sleep(delay_s)
            yield record

    return stage
