"""``kerchief live``: wire a source, the pipeline's stages and the Rerun sink together.

The viewer targets, any combination:

- ``save``: a ``.rrd`` file (temp name, renamed when the run ends);
- ``serve``: a gRPC server in this process plus a web viewer, both on ``bind``
  (127.0.0.1 unless the user asks otherwise);
- ``screenshot``: after the run, a headless viewer on 127.0.0.1 opens the recording and
  saves a PNG of the dashboard (at the last frame);
- otherwise a native viewer spawned on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kerchief.errors import ConfigError
from kerchief.live.runner import run_live, slowed
from kerchief.pacing import paced
from kerchief.sinks import rerun_viewer as viewers
from kerchief.sinks.rerun_sink import RerunSink


@dataclass(frozen=True)
class ViewerTargets:
    save: str | None = None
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
        if self.screenshot is not None and not str(self.screenshot).endswith(".png"):
            raise ConfigError(f"--screenshot {self.screenshot!r}: the file name must end in .png")

        if self.spawn is False and self.save is None and not self.serve and not self.screenshot:
            raise ConfigError(
                "nothing to show the dashboard on: give --save, --serve or --screenshot"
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
    from kerchief.stage.options import ProcessOptions, with_rig_defaults
    from kerchief.stage.prepare import iter_frame_records, prepare_session

    if not (speed >= 0 and speed != float("inf")):
        raise ConfigError(
            f"--speed must be a finite number >= 0 (0: as fast as possible), got {speed}"
        )
    options = with_rig_defaults(options or ProcessOptions(), session_dir)
    prepared = prepare_session(session_dir, options)

    def process(frames):
        return iter_frame_records(prepared, options, frames=frames)

    stage = slowed(process, extra_delay_s) if extra_delay_s > 0 else process
    frames = prepared.reader.frames(stop=None)
    if max_frames is not None:
        frames = (f for n, f in enumerate(frames) if n < max_frames)
    return _run(
        prepared.context, paced(frames, speed), stage, targets, queue_size, on_ready, stop,
        drop_oldest=speed > 0,
    )  # fmt: skip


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
            stats = run_live(
                frames, stage, sink, queue_size=queue_size, stop=stop, drop_oldest=drop_oldest
            )
            if serve is not None and targets.hold_s > 0:
                _hold(targets.hold_s, stop)
        finally:
            sink.close()
        result.update(stats.to_dict())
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


# the wiring for any source: live_sources (camera + CAN, the twin) calls it too
run_dashboard = _run


def _hold(seconds: float, stop: threading.Event | None) -> None:
    """Keep the server up for viewers still watching; Ctrl-C ends the wait early."""
    with contextlib.suppress(KeyboardInterrupt):
        (stop or threading.Event()).wait(None if seconds == float("inf") else seconds)
