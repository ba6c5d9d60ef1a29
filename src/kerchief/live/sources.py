"""Live sources for ``kerchief live --camera sim|realsense|bag:PATH --can sim|IFACE:CHANNEL``.

A live source is a frame iterator plus the session's
:class:`~kerchief.stage.timeline.SessionTimeline`, which every frame (onto the clock, as it
arrives) and the CAN traffic are pushed into:

- ``--camera sim --can sim``: the synthetic twin (:class:`kerchief.twin.run.TwinRun`)
  run at real speed, paced by each frame's exposure time like ``kerchief record``; each
  frame's CAN messages are pushed just before the frame is handed on.
- ``--camera realsense`` (first camera attached) or ``bag:PATH`` (a recording, paced at its
  recorded speed) through :class:`~kerchief.sources.realsense.RealSenseSource`;
  ``--can IFACE:CHANNEL`` a python-can bus read in a background thread.

The processing stage is process's :func:`~kerchief.stage.measure.measure_frames` reading
the timeline (:mod:`kerchief.live.stage`), and yields the same
:class:`~kerchief.types.FrameRecord` as process; the live runner and the Rerun sink do
the rest.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from kerchief.checks import check_duration_s
from kerchief.errors import ConfigError, DataError
from kerchief.live.stage import live_stage
from kerchief.pacing import Pacer
from kerchief.stage.options import ProcessOptions
from kerchief.stage.timeline import SessionTimeline, session_timeline
from kerchief.types import Frame, SessionContext


@dataclass
class LiveSource:
    """A started source: context for the sink, frames, the timeline they and CAN feed."""

    context: SessionContext
    frames: Iterator[Frame]
    timeline: SessionTimeline | None
    closers: list[Callable[[], None]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    ended: threading.Event = field(default_factory=threading.Event)  # frames ran out

    def close(self) -> None:
        while self.closers:
            with contextlib.suppress(Exception):  # closing must not hide the run's own error
                self.closers.pop()()


def parse_can(spec: str | None) -> str | None:
    """``sim`` | ``none`` | ``INTERFACE:CHANNEL`` (checked against python-can's interfaces)."""
    from kerchief.capture.can_io import parse_interface

    if spec is None or spec == "none":
        return None
    if spec == "sim":
        return spec
    parse_interface(spec)
    return spec


def _open_recorder(record_dir: str | None, manifest: Any, with_can: bool, rig=None):
    """A session writer for ``--record``: colour stored losslessly (PNG), so the recorded
    session holds exactly the pixels the live stage measured; the rig stored beside."""
    if record_dir is None:
        return None, manifest
    from kerchief.capture.session_writer import SessionWriter

    camera = manifest.camera.model_copy(update={"color_format": "png"})
    manifest = manifest.model_copy(update={"camera": camera})
    writer = SessionWriter(record_dir, manifest, with_can=with_can)
    if rig is not None:
        rig.store(record_dir)
    return writer, writer.manifest


def _rig_parts(rig, manifest: Any, keep_cloth: bool) -> tuple[Any, Any]:
    """(manifest with the rig's geometry and cloth, the rig's wrist protocol or None)."""
    if rig is None:
        return manifest, None
    updated = rig.apply_to_manifest(manifest)
    if keep_cloth:  # the twin's own cloth description (its area is the rig's)
        updated = updated.model_copy(update={"handkerchief": manifest.handkerchief})
    return updated, rig.protocol()


def open_twin_source(
    strategy: str,
    duration_s: float,
    seed: int,
    stop: threading.Event,
    record_dir: str | None = None,
    rig=None,
    options: ProcessOptions | None = None,
) -> LiveSource:
    """The twin at real speed: frames and CAN as they would arrive from the hardware;
    ``rig`` (a loaded :class:`~kerchief.capture.rig.Rig`): the twin built and decoded as
    the rig describes."""
    from kerchief.twin.config import TwinConfig
    from kerchief.twin.run import TwinRun

    cfg = TwinConfig(start_host_ns=None, realtime=True)
    run = TwinRun(strategy, duration_s, seed, cfg, rig=rig)
    manifest, protocol = _rig_parts(rig, run.manifest(), keep_cloth=True)
    writer, manifest = _open_recorder(record_dir, manifest, with_can=True, rig=rig)
    timeline = session_timeline(manifest, protocol, options or ProcessOptions(seed=seed))
    steps = run.steps()

    def frames() -> Iterator[Frame]:
        pacer = Pacer(1.0, stop)  # real time; a set stop ends the wait
        try:
            for step in steps:
                if stop.is_set():
                    return
                pacer.wait(step.truth["exposure_t_ns"])
                timeline.push_batch(step.can_messages)  # a control step's frames at once
                if writer is not None:
                    for msg in step.can_messages:
                        writer.write_can(msg)
                if step.frame is not None:
                    if writer is not None:
                        writer.add_frame(step.frame)
                    timeline.exposure_of(step.frame)  # onto the clock even if dropped later
                    yield step.frame
        finally:
            timeline.end_can()
            source.ended.set()

    context = SessionContext(record_dir or "live-twin", manifest, float(manifest.camera.fps))
    source = LiveSource(context, frames(), timeline, info={"camera": "sim", "can": "sim"})
    source.closers += [steps.close, source.frames.close]  # steps.close ends the control child
    if writer is not None:
        source.closers.insert(0, writer.close)  # closed last, after the frames stop
        source.info["recorded"] = str(record_dir)
    return source


def open_device_source(
    camera: str, can_spec: str | None, strategy: str, duration_s: float | None,
    stop: threading.Event, record_dir: str | None = None, max_pair_gap_ms: float | None = None,
    rig=None, playback: str | None = None, options: ProcessOptions | None = None,
) -> LiveSource:  # fmt: skip
    """A RealSense camera (or recording) and, if given, a CAN bus read in a thread.
    ``playback``: with ``realsense``, a recording played as the camera (real time, drops
    counted as for a camera)."""
    from kerchief.capture.can_io import BusReader, open_bus
    from kerchief.capture.manifest import SessionManifest, StrategyModel
    from kerchief.control.strategies import make_strategy
    from kerchief.pacing import paced
    from kerchief.recording.record import parse_camera
    from kerchief.sources.realsense import RealSenseSource

    kind, path = parse_camera(camera)
    make_strategy(strategy)  # an unknown name fails here, before any device is opened
    if playback is not None and kind != "realsense":
        raise ConfigError("--playback FILE goes with --camera realsense")
    live_camera = kind == "realsense" and playback is None
    camera_options = rig.camera_options() if rig is not None and live_camera else {}
    camera_source = RealSenseSource(
        file=path, max_pair_gap_ms=max_pair_gap_ms, playback=playback, **camera_options
    )
    if live_camera and len(camera_source.rs.context().query_devices()) == 0:
        # asked first: librealsense's pipeline waits ~15 s before it says the same
        raise DataError("no RealSense camera is attached (connect one, or use --camera sim)")
    camera_source.open()  # no camera attached / unreadable file: DataError, one line
    source = LiveSource(None, iter(()), None, info={"camera": camera, "can": can_spec})  # type: ignore[arg-type]
    source.closers.append(camera_source.close)
    source.info["camera_source"] = camera_source
    try:
        manifest = SessionManifest(
            source=f"kerchief live ({camera})",
            camera=camera_source.camera(),
            strategy=StrategyModel(name=strategy),
        )
        manifest, protocol = _rig_parts(rig, manifest, keep_cloth=False)
        writer, manifest = _open_recorder(
            record_dir, manifest, with_can=can_spec is not None, rig=rig
        )
        if writer is not None:
            source.closers.insert(0, writer.close)
            source.info["recorded"] = str(record_dir)
        name = record_dir or f"live-{kind}"
        source.context = SessionContext(name, manifest, float(manifest.camera.fps))
        source.timeline = session_timeline(manifest, protocol, options or ProcessOptions())
        if can_spec is not None:
            bus = open_bus(can_spec, **(rig.bus_options() if rig is not None else {}))
            source.closers.append(bus.shutdown)
            timeline = source.timeline

            def on_batch(msgs) -> None:
                timeline.push_batch(msgs)
                if writer is not None:
                    for msg in msgs:
                        writer.write_can(msg)

            # the bus failing ends the wrist feed, not the dashboard (its error is reported);
            # when reading ends, frames waiting for a sample stop waiting; messages reach the
            # timeline in batches of at most 5 ms (one decode per batch, not per message)
            reader = BusReader(bus, on_batch=on_batch, on_end=timeline.end_can,
                               name="kerchief-live-can").start()  # fmt: skip
            source.info["can_reader"] = reader
            source.closers.append(reader.stop)
        else:
            source.timeline.end_can()  # no bus: nothing to wait for
    except BaseException:
        source.close()
        raise

    def frames() -> Iterator[Frame]:
        t_end = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                # live: the newest frame (older ones dropped by the camera); a file: in order
                frame = camera_source.read_latest(timeout_s=1.0)
                if frame is None:
                    return
                if writer is not None:
                    writer.add_frame(frame)
                timeline.exposure_of(frame)  # onto the clock even if dropped later
                yield frame
        finally:
            source.ended.set()

    # a recording carries device time only: replay it at its recorded pace
    timeline = source.timeline
    raw = frames()
    source.frames = paced(raw, 1.0) if kind == "bag" else raw
    source.closers.append(raw.close)
    return source


def run_live_sources(
    camera: str,
    can: str | None,
    targets: Any,
    *,
    strategy: str = "accel",
    duration_s: float | None = None,
    seed: int = 0,
    queue_size: int = 1,
    on_ready: Any = None,
    stop: threading.Event | None = None,
    options: ProcessOptions | None = None,
    record_dir: str | None = None,
    rig=None,
    max_pair_gap_ms: float | None = None,
    playback: str | None = None,
) -> dict[str, Any]:
    """``kerchief live --camera ... --can ...``: a live source into the dashboard ``targets``
    (a :class:`~kerchief.live.dashboard.ViewerTargets`). ``can``: None means sim with
    the twin and is refused otherwise ("none": a camera without CAN). ``options``: how
    frames are measured (default: process's defaults with ``seed``); ``record_dir``: also
    write the session (every frame the source delivered, and the CAN traffic) there."""
    from kerchief.live.dashboard import first_signal_stops, run_dashboard
    from kerchief.recording.record import parse_camera

    kind, _ = parse_camera(camera)
    if can is None and kind != "sim":
        raise ConfigError(f"--camera {camera} needs --can INTERFACE:CHANNEL (or --can none)")
    can = parse_can("sim" if can is None else can)
    check_duration_s(duration_s)
    if (kind == "sim") != (can == "sim"):
        raise ConfigError(
            "--camera sim and --can sim go together (the twin simulates both); a real camera "
            "takes a real CAN interface such as socketcan:can0, or --can none"
        )
    if playback is not None and kind != "realsense":
        raise ConfigError("--playback FILE goes with --camera realsense")
    if kind == "sim" and max_pair_gap_ms is not None:
        raise ConfigError("--max-pair-gap-ms goes with a RealSense camera or recording")
    stop = stop or threading.Event()
    interrupted: list[bool] = []
    options = options or ProcessOptions(seed=seed)
    if kind == "sim":
        from kerchief.twin.run import MAX_TWIN_DURATION_S

        twin_s = MAX_TWIN_DURATION_S if duration_s is None else duration_s
        source = open_twin_source(strategy, twin_s, seed, stop, record_dir, rig, options)
    else:
        source = open_device_source(
            camera,
            can,
            strategy,
            duration_s,
            stop,
            record_dir,
            max_pair_gap_ms,
            rig=rig,
            playback=playback,
            options=options,
        )
    try:
        stage = live_stage(source.context, source.timeline, options)
        # the runner keeps its own stop event: ``stop`` ends the source, and what is
        # already queued still reaches the sink
        with first_signal_stops(stop, interrupted, source.ended):
            result = run_dashboard(
                source.context, source.frames, stage, targets, queue_size, on_ready, None
            )
    finally:
        stop.set()  # the CAN reader thread, if any
        source.close()
    result.update(camera=camera, can=can or "none", strategy=strategy)
    result["interrupted"] = bool(interrupted)
    if "recorded" in source.info:
        result["recorded"] = source.info["recorded"]
    if source.timeline is not None and can is not None:
        result["can_frames"] = source.timeline.stats.frames
        result["encoder_rows"] = source.timeline.encoder_rows
    if "camera_source" in source.info:  # frames the camera gave that never reached the stage
        result["camera_dropped_frames"] = source.info["camera_source"].dropped_frames
    reader = source.info.get("can_reader")
    if reader is not None and reader.error is not None:
        result["can_error"] = reader.error
    return result
