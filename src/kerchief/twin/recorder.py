"""Writing a twin run as a session folder plus ``truth/``, one :class:`TwinStep` at a time.

Used by ``record_twin_session`` (the twin's own controller) and by the learning
environment (a policy's commands): the same session either way. One worker thread encodes
and writes frames (OpenCV releases the GIL) while the next frame is simulated; a single
worker keeps frames.csv in order; at most 4 frames are in flight.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path
from typing import Protocol

from kerchief.capture.manifest import SessionManifest, write_manifest
from kerchief.twin.config import TwinConfig
from kerchief.twin.steps import TwinResult, TwinStep
from kerchief.twin.truth import TruthWriter

MAX_IN_FLIGHT = 4


class Run(Protocol):
    """What the recorder needs of a :class:`~kerchief.twin.run.TwinRun`."""

    config: TwinConfig
    can_dropped: int
    safety_stop: str | None
    controller_counts: dict  # the controller's limit clamps and saturated cycles

    def manifest(self) -> SessionManifest: ...

    def clock_truth(self) -> dict: ...


class TwinRecorder:
    """``with TwinRecorder(out, run) as rec: rec.add(step) ...; rec.finish(result)``."""

    def __init__(
        self,
        out_dir: str | os.PathLike,
        run: Run,
        *,
        manifest: SessionManifest | None = None,
        overwrite: bool = False,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.run = run
        self.manifest = manifest or run.manifest()
        self.overwrite = overwrite
        self.frames_written = 0
        self.frames_dropped = 0
        self._stack = ExitStack()
        self._pending: deque = deque()
        self._pool: ThreadPoolExecutor | None = None

    def __enter__(self) -> TwinRecorder:
        from kerchief.capture.session_writer import SessionWriter

        with ExitStack() as stack:
            self.writer = stack.enter_context(
                SessionWriter(self.out_dir, self.manifest, overwrite=self.overwrite)
            )
            self.truth = stack.enter_context(
                TruthWriter(self.out_dir, write_masks=self.run.config.write_masks)
            )
            self.truth.write_clock(self.run.clock_truth())
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="twin-writer")
            self._stack = stack.pop_all()
        return self

    @property
    def can_messages_written(self) -> int:
        return self.writer.can_messages_written

    def add(self, step: TwinStep) -> None:
        pending = self._pending
        while len(pending) >= MAX_IN_FLIGHT or (pending and pending[0].done()):
            pending.popleft().result()
        for msg in step.can_messages:
            self.writer.write_can(msg)
        if step.frame is not None:
            pending.append(self._pool.submit(self.writer.add_frame, step.frame))
            self.frames_written += 1
        else:
            self.frames_dropped += 1
        self.truth.write_frame(step.truth, step.mask, step.positions_m)

    def drain(self) -> None:
        """Wait until every frame handed over is written."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        while self._pending:
            self._pending.popleft().result()

    def finish(self, result: TwinResult) -> dict:
        """Fill ``result``'s counts, write truth/summary.json; returns that summary."""
        self.drain()
        result.frames_written, result.frames_dropped = self.frames_written, self.frames_dropped
        result.can_messages_written = self.writer.can_messages_written
        result.can_messages_dropped = self.run.can_dropped
        result.safety_stop = self.run.safety_stop
        result.controller = self.run.controller_counts
        if result.controller:  # in the manifest too, so `process` and the report show them
            extra = {**self.writer.manifest.extra, "controller": result.controller}
            self.writer.manifest = self.writer.manifest.model_copy(update={"extra": extra})
            write_manifest(self.writer.root, self.writer.manifest)
        result.duration_s = (self.frames_written + self.frames_dropped) / self.run.config.camera.fps
        result.truth = self.truth.finish(result.to_dict())
        return result.truth

    def __exit__(self, *exc) -> None:
        try:
            self.drain()
        finally:
            self._stack.close()
