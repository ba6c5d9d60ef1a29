"""The measuring stage for live sources: the same :func:`~kerchief.stage.measure.
measure_frames` as process, reading the same :class:`~kerchief.stage.timeline.
SessionTimeline`, which the live source feeds as frames and CAN messages arrive."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from kerchief.stage.measure import Calibration, measure_frames
from kerchief.stage.options import ProcessOptions
from kerchief.stage.timeline import STALL_S, SessionTimeline
from kerchief.types import Frame, FrameRecord, SessionContext


class LiveContext:
    """A live source's per-frame values from its timeline: before a frame is measured the
    stage waits for the CAN samples after the frame that its interpolation needs, until
    the data show they will not come (nothing within the timeline's ``wait_ns`` of the
    exposure) or, should the source stall, ``wait_ns`` plus :data:`STALL_S` of wall time."""

    def __init__(self, timeline: SessionTimeline, *, wait: bool = True) -> None:
        self.origin_ns: int | None = None
        self.timeline = timeline
        # wait=False: a caller that feeds the timeline itself between frames (the learning
        # environment) cannot wait for what it has not pushed yet
        self.wait_s = timeline.wait_ns / 1e9 + STALL_S if wait else 0.0

    def time_ns(self, frame: Frame) -> int | None:
        return self.timeline.exposure_of(frame)

    def signals(self, frame: Frame, t_ns: int) -> tuple[dict[str, float], list[str]]:
        if self.wait_s > 0:
            self.timeline.wait_for(t_ns, self.wait_s)
        return self.timeline.signals_at(t_ns)

    def simulated(self, frame: Frame, t_ns: int) -> tuple[float, Any, Any] | None:
        if self.wait_s > 0:
            self.timeline.wait_for(t_ns, self.wait_s)
        return self.timeline.simulated_at(t_ns)


def live_stage(
    context: SessionContext, timeline: SessionTimeline, options: ProcessOptions
) -> Callable[[Iterator[Frame]], Iterator[FrameRecord]]:
    """The measuring stage (frames in, records out) for a live source: the same
    :func:`~kerchief.stage.measure.measure_frames` as process, with a live context."""
    calibration = Calibration.from_manifest(context.manifest)

    def stage(frames: Iterator[Frame]) -> Iterator[FrameRecord]:
        # registered frame by frame: reading ahead would take frames from the live queue
        return measure_frames(frames, LiveContext(timeline), calibration, options, workers=0)

    return stage
