"""The measuring stage for live sources: the same :func:`~kerchief.stage.measure.
measure_frames` as process, with a context fed in real time (online clock fit, the wrist
state decoded from CAN as it arrives, the simulator advanced to each frame)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from kerchief.live.wrist import LiveSimulator, LiveWristState
from kerchief.stage.measure import Calibration, measure_frames
from kerchief.stage.options import ProcessOptions
from kerchief.stage.simulate import SIM_ENSEMBLE
from kerchief.types import Frame, FrameRecord, SessionContext


class OnlineClock:
    """Frame times on the host clock from device timestamps, fitted as frames arrive.

    Arrival = exposure + latency that is never negative, so the smallest host - device
    difference seen so far is the best offset (the running lower envelope; drift, tens of
    ppm, is below a millisecond over a minute). Frames without a device time keep ``t_ns``.
    """

    def __init__(self) -> None:
        self.offset_ns: int | None = None

    def host_ns(self, frame: Frame) -> int:
        device = frame.device_t_ns
        if device is None or device < 0:
            return int(frame.t_ns)
        diff = int(frame.t_ns) - int(device)
        if self.offset_ns is None or diff < self.offset_ns:
            self.offset_ns = diff
        return int(device) + self.offset_ns


class LiveContext:
    """A live source's per-frame time (online clock fit minus the calibrated latency), the
    wrist state fed from CAN at that time, and the simulator advanced to it."""

    def __init__(
        self, calibration: Calibration, wrist: LiveWristState | None, sim: LiveSimulator | None
    ) -> None:
        self.origin_ns: int | None = None
        self.clock = OnlineClock()
        self.latency_ns = calibration.latency_ns
        self.wrist = wrist
        self.sim = sim

    def time_ns(self, frame: Frame) -> int | None:
        return self.clock.host_ns(frame) - self.latency_ns

    def signals(self, frame: Frame, t_ns: int) -> dict[str, float]:
        return self.wrist.values_at(t_ns) if self.wrist is not None else {}

    def simulated(self, frame: Frame, t_ns: int) -> tuple[float, Any, Any] | None:
        if self.sim is None or not self.sim.advance_to(t_ns):
            return None
        return self.sim.unfolding(), self.sim.positions_m, self.sim.contact_m


def live_stage(
    context: SessionContext, wrist: LiveWristState | None, options: ProcessOptions
) -> Callable[[Iterator[Frame]], Iterator[FrameRecord]]:
    """The measuring stage (frames in, records out) for a live source: the same
    :func:`~kerchief.stage.measure.measure_frames` as process, with a live context."""
    from kerchief.sim import SimParams

    manifest = context.manifest
    calibration = Calibration.from_manifest(manifest)
    sim = None
    if options.simulate and wrist is not None:
        params = SimParams(tip_radius_m=float(manifest.handkerchief.tip_radius_m))
        if options.sim_params:  # a fitted model (ProcessOptions.sim_params)
            params = params.with_(**options.sim_params["params"])
        sim = LiveSimulator(wrist, params, seed=options.seed, ensemble=SIM_ENSEMBLE)

    def stage(frames: Iterator[Frame]) -> Iterator[FrameRecord]:
        live = LiveContext(calibration, wrist, sim)
        return measure_frames(frames, live, calibration, options)

    return stage
