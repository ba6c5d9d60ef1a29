"""The live runner: bounded drop-oldest queues, accounting of dropped frames, errors."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from kerchief.errors import ConfigError
from kerchief.live.runner import DropOldestQueue, run_live, slowed
from kerchief.pacing import paced
from kerchief.types import Frame, FrameRecord


def _frames(n: int, period_ns: int = 1_000_000):
    img, depth = np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16)
    return [Frame(i, 10**9 + i * period_ns, img, depth) for i in range(n)]


def _measure(frames):
    for f in frames:
        yield FrameRecord(f, {"frame_index": f.index, "t_ns": f.t_ns, "unfolding": 0.5})


class ListSink:
    def __init__(self) -> None:
        self.records: list[FrameRecord] = []

    def write(self, record: FrameRecord) -> None:
        self.records.append(record)


def test_queue_drops_the_oldest_and_never_grows():
    q = DropOldestQueue(2)
    for i in range(5):
        q.put(i)
    q.close()
    assert list(q) == [3, 4] and q.dropped == 3 and q.max_depth == 2


def test_slow_processing_drops_frames_and_counts_them():
    frames = _frames(40)
    sink = ListSink()
    stats = run_live(paced(frames, speed=1.0), slowed(_measure, 0.01), sink, queue_size=1)
    logged = [r.frame.index for r in sink.records]
    assert stats.frames_in == 40 and stats.frames_logged == len(logged)
    assert stats.dropped > 0 and stats.frames_logged + stats.dropped == 40
    assert logged == sorted(logged) and set(logged) <= set(range(40))
    assert logged[-1] == 39  # the newest frame always gets through
    assert stats.max_queue_depth <= 1
    # the count the sink sees is running and ends at the total
    drops = [r.extras["dropped_frames"] for r in sink.records]
    assert drops == sorted(drops) and drops[-1] == stats.dropped
    assert all("received_ns" in r.extras for r in sink.records)
    assert len(stats.latencies_ms) == stats.frames_logged


def test_camera_drops_and_live_drops_are_each_counted_once():
    """Frames the camera never delivered (gaps in its index) count as the camera's; frames
    the runner dropped to keep up count as live's, never as both."""
    missing = {3, 4, 11, 25}
    frames = [f for f in _frames(40) if f.index not in missing]
    sink = ListSink()
    stats = run_live(paced(frames, speed=1.0), slowed(_measure, 0.01), sink, queue_size=1)
    assert stats.camera_dropped == len(missing)
    assert stats.dropped > 0 and stats.frames_logged + stats.dropped == len(frames)
    for r in sink.records:  # running counts, up to the logged frame
        assert r.extras["camera_dropped_frames"] == sum(m < r.frame.index for m in missing)
    assert sink.records[-1].extras["camera_dropped_frames"] == len(missing)
    assert stats.to_dict()["camera_dropped_frames"] == len(missing)


def test_no_drops_when_the_consumer_keeps_up():
    frames = _frames(20, period_ns=20_000_000)  # 50 fps, processing is instant
    sink = ListSink()
    stats = run_live(paced(frames, speed=1.0), _measure, sink, queue_size=4)
    assert stats.frames_logged == 20 and stats.dropped == 0


def test_errors_in_processing_reach_the_caller():
    def broken(frames):
        for f in frames:
            raise RuntimeError(f"segmenter failed on frame {f.index}")
            yield

    with pytest.raises(RuntimeError, match=r"segmenter failed on frame \d"):
        run_live(_frames(3), broken, ListSink())


def test_pacing_follows_the_recorded_clock_and_rejects_bad_speed():
    frames = _frames(6, period_ns=10_000_000)  # 50 ms of recording
    t0 = time.monotonic()
    list(paced(frames, speed=2.0))
    assert time.monotonic() - t0 >= 0.025 - 1e-3  # half the recorded span at 2x
    with pytest.raises(ConfigError, match="--speed must be >= 0"):
        list(paced(frames, speed=-1.0))
    with pytest.raises(ConfigError, match="queue size"):
        DropOldestQueue(0)
    assert math.isnan(run_live([], _measure, ListSink()).to_dict()["latency_ms_p95"])


def test_a_replay_paces_from_when_the_stage_is_done_with_the_first_frame():
    """The one-off start (the first frame's initialisation) holds the replay's clock: the
    frames behind it are not released (and so not dropped) until the stage is done with it,
    then follow at their recorded pace."""
    import threading

    from kerchief.live.dashboard import paced_after_first

    frames = _frames(4, period_ns=10_000_000)  # 100 fps
    first_done, stop = threading.Event(), threading.Event()
    out: list[tuple[int, float]] = []
    gen = paced_after_first(iter(frames), 1.0, first_done, stop)
    reader = threading.Thread(target=lambda: out.extend((f.index, time.monotonic()) for f in gen))
    reader.start()
    time.sleep(0.3)
    assert [i for i, _ in out] == [0]  # the rest wait for the stage
    released = time.monotonic()
    first_done.set()
    reader.join(5.0)
    assert [i for i, _ in out] == [0, 1, 2, 3]
    assert all(t >= released for _, t in out[1:])
    assert out[3][1] - out[1][1] >= 0.02 - 1e-3  # frames 1..3 keep their 10 ms spacing


def test_the_callers_stop_is_read_never_set():
    """``live --serve --hold`` waits on the stop event it gave the runner after the source
    ends: the runner ending its own threads must leave it unset."""
    stop = threading.Event()
    stats = run_live(_frames(5), _measure, ListSink(), stop=stop, drop_oldest=False)
    assert stats.frames_logged == 5 and not stop.is_set()
    stop.set()  # a set stop ends the source before its first frame
    assert run_live(_frames(5), _measure, ListSink(), stop=stop).frames_in == 0
