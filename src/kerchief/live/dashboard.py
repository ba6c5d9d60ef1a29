"""``kerchief live``: wire a source, the pipeline's stages and the Rerun sink together.

The viewer targets, any combination:

- ``save``: a ``.rrd`` file (temp name, renamed when the run ends);
- ``metrics``: the metrics table of every frame measured (the columns of process's
  ``metrics.parquet``), written whole when the run ends;
- ``serve``: a gRPC server in this process plus a web viewer, both on ``bind``
  (127.0.0.1 unless the user asks otherwise);
- ``screenshot``: after the run, a headless viewer on 127.0.0.1 opens the recording and
  saves a PNG of the dashboard (at the last frame);
- otherwise a native viewer spawned on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kerchief.errors import ConfigError
from kerchief.live.runner import run_live, slowed
from kerchief.pacing import paced
from kerchief.sinks import rerun_viewer as viewers
from kerchief.sinks.rerun_sink import RerunSink
from kerchief.types import Frame


@dataclass(frozen=True)
class ViewerTargets:
    save: str | None = None
    metrics: str | None = None  # also write the measured frames' metrics table here
    serve: bool = False
    bind: str = viewers.LOCALHOST
    grpc_port: int | None = None
    web_port: int | None = None
    screenshot: str | None = None
    spawn: bool | None = None  # None: spawn a local viewer when nothing else is asked for
    hold_s: float = 0.0  # with serve: keep serving this long after the source ends (inf: Ctrl-C)

    def __post_init__(self) -> None:
        viewers.check_bind(self.bind)
        if self.save is not None and not str(self.save).endswith(".rrd"):
            raise ConfigError(f"--save {self.save!r}: the file name must end in .rrd")
        if self.metrics is not None and not str(self.metrics).endswith(".parquet"):
            raise ConfigError(f"--metrics {self.metrics!r}: the file name must end in .parquet")
        if self.screenshot is not None and not str(self.screenshot).endswith(".png"):
            raise ConfigError(f"--screenshot {self.screenshot!r}: the file name must end in .png")

        shown = self.save or self.serve or self.screenshot or self.metrics
        if self.spawn is False and not shown:
            raise ConfigError(
                "nothing to show the dashboard on: give --save, --serve, --screenshot or --metrics"
            )

    @property
    def wants_spawn(self) -> bool:
        if self.spawn is not None:
            return self.spawn
        return self.save is None and not self.serve and self.screenshot is None


def replay_session(
    session_dir: str | os.PathLike,
    targets: ViewerTargets,
    *,
    speed: float = 1.0,
    options: Any = None,
    queue_size: int = 1,
    extra_delay_s: float = 0.0,
    max_frames: int | None = None,
    on_ready: Any = None,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Replay a recorded session through the measuring stage into the dashboard, at
    ``speed`` times its recorded pace. ``options``: a :class:`~kerchief.stage.options.
    ProcessOptions` (default: process's defaults), so a replay shows what process computes.

    At ``speed`` 0 (as fast as possible) the stages apply back-pressure and every frame is
    processed; at a real-time pace a stage that falls behind drops the oldest frame, as it
    would live, and the drops are counted.
    """
    from kerchief.capture.problems import Problems
    from kerchief.stage.measure import FRAME_WORKERS
    from kerchief.stage.options import ProcessOptions, with_rig_defaults
    from kerchief.stage.prepare import iter_frame_records, prepare_session

    if not (speed >= 0 and speed != float("inf")):
        raise ConfigError(
            f"--speed must be a finite number >= 0 (0: as fast as possible), got {speed}"
        )
    options = with_rig_defaults(options or ProcessOptions(), session_dir)
    prepared = prepare_session(session_dir, options)

    first_measured = threading.Event()

    def taken(frames):
        for frame in frames:
            yield frame
            # back here when the stage asks for the next frame: the last one is done
            first_measured.set()

    reader = prepared.reader
    # the sink logs the session's own JPEG, not a re-encoding of its decoded pixels (the
    # index's problems are the reader's to count, once)
    rows = reader.index_rows(Problems())
    colour_files = {row.index: str(reader.root / row.color_file) for row in rows}

    def process(frames):
        # paced: each frame as it comes (a read-ahead would wait for the next frames)
        workers = 0 if speed > 0 else FRAME_WORKERS
        records = iter_frame_records(prepared, options, frames=taken(frames), workers=workers)
        for record in records:
            if record.frame.index in colour_files:
                record.extras["color_file"] = colour_files[record.frame.index]
            yield record

    stage = slowed(process, extra_delay_s) if extra_delay_s > 0 else process
    stop = stop or threading.Event()
    frames = prepared.reader.frames(stop=None)
    if max_frames is not None:
        frames = (f for n, f in enumerate(frames) if n < max_frames)
    interrupted: list[bool] = []
    with first_signal_stops(stop, interrupted):
        result = _run(
            prepared.context, paced_after_first(frames, speed, first_measured, stop), stage,
            targets, queue_size, on_ready, stop, drop_oldest=speed > 0,
        )  # fmt: skip
    result["interrupted"] = bool(interrupted)
    return result


def paced_after_first(
    frames: Iterator[Frame], speed: float, first_measured: threading.Event,
    stop: threading.Event,
) -> Iterator[Frame]:  # fmt: skip
    """The first frame at once, the rest at ``speed`` times their recorded pace from when
    the stage is done with the first one: the one-off start (compiled kernels loaded, the segmenter's
    first-frame initialisation, a second or more) is not a backlog of the replay's pace,
    so it does not drop the frames behind it. A live camera cannot wait: there they drop."""
    it = iter(frames)
    first = next(it, None)
    if first is None:
        return
    yield first
    if speed > 0:
        while not first_measured.wait(0.1):
            if stop.is_set():
                return
    yield from paced(it, speed)


def _run(
    context, frames, stage, targets: ViewerTargets, queue_size, on_ready, stop,
    drop_oldest: bool = True,
) -> dict[str, Any]:  # fmt: skip
    started: list[viewers.ViewerProcess] = []
    scratch = None
    save = targets.save
    if targets.screenshot is not None and save is None:
        # the screenshot is rendered from the recording after the run, so the (CPU-hungry)
        # software-rendered viewer does not compete with the pipeline while it runs
        scratch = tempfile.TemporaryDirectory(prefix="kerchief-live-")
        save = str(Path(scratch.name) / "live.rrd")
    try:
        connect = None
        if targets.wants_spawn:
            local = viewers.spawn_viewer(viewers.LOCALHOST)
            started.append(local)
            connect = local.url
        serve = None
        if targets.serve:
            serve = (targets.bind, targets.grpc_port or viewers.free_port(targets.bind))
        sink = None  # only a metrics table asked for: no recording
        if save is not None or serve is not None or connect is not None:
            sink = RerunSink(save, serve=serve, connect_url=connect, columns=False)
            sink.open(context)
        result: dict[str, Any] = {"session": context.session_dir}
        try:
            if serve is not None:
                grpc = viewers.grpc_url(viewers.connect_host(targets.bind), serve[1])
                web = viewers.serve_web_viewer(grpc, targets.bind, targets.web_port)
                started.append(web)
                result.update(grpc_url=grpc, web_url=web.web_url, bind=targets.bind)
            if on_ready is not None:
                on_ready(result, started)
            table = _MetricsTable() if targets.metrics is not None else None
            stats = run_live(
                frames, stage, sink, queue_size=queue_size, stop=stop, drop_oldest=drop_oldest,
                on_record=None if table is None else table.write,
            )  # fmt: skip
            if serve is not None and targets.hold_s > 0:
                _hold(targets.hold_s, stop)
        finally:
            if sink is not None:
                sink.close()
        result.update(stats.to_dict())
        if table is not None:
            result["metrics"] = table.save(targets.metrics)
        if targets.save is not None:
            result["saved"] = str(Path(targets.save))
        if targets.screenshot is not None:
            result["screenshot"] = str(viewers.screenshot_of_recording(save, targets.screenshot))
        return result
    finally:
        for viewer in reversed(started):
            viewer.stop()
        if scratch is not None:
            scratch.cleanup()


@contextlib.contextmanager
def first_signal_stops(
    stop: threading.Event, interrupted: list[bool], ended: threading.Event | None = None
) -> Iterator[None]:
    """First Ctrl-C or SIGTERM: stop the source; what is queued is logged and the recording
    (``--save``, ``--record``) finished. A second one, or one after the source has ended
    (``--serve --hold``), raises KeyboardInterrupt: the finishing stops at once, and the
    sink still renames what it wrote into place (the last complete messages)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame) -> None:
        if interrupted or (ended is not None and ended.is_set()):
            raise KeyboardInterrupt
        interrupted.append(True)
        stop.set()

    for s in previous:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


class _MetricsTable:
    """The measured records as process's metrics table (its sink), written at the end."""

    def __init__(self) -> None:
        from kerchief.processing.process import MetricsTableSink

        self.sink = MetricsTableSink()
        self.write = self.sink.write

    def save(self, path: str) -> str:
        from kerchief.fileio.atomic import atomic_path

        with atomic_path(Path(path)) as tmp:
            self.sink.table().to_parquet(tmp, index=False)
        return str(Path(path))


# the wiring for any source: live_sources (camera + CAN, the twin) calls it too
run_dashboard = _run


def _hold(seconds: float, stop: threading.Event | None) -> None:
    """Keep the server up for viewers still watching; Ctrl-C ends the wait early."""
    with contextlib.suppress(KeyboardInterrupt):
        (stop or threading.Event()).wait(None if seconds == float("inf") else seconds)
