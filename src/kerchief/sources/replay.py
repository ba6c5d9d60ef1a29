"""Replay a recorded session folder as a frame source (optionally at its recorded pace)."""

from __future__ import annotations

import os
import time

from kerchief.capture.manifest import CameraModel
from kerchief.capture.session_reader import SessionReader
from kerchief.sources.base import FrameSource
from kerchief.types import Frame


class SessionReplaySource(FrameSource):
    def __init__(self, path: str | os.PathLike, realtime: bool = False) -> None:
        super().__init__()
        self.reader = SessionReader(path)
        self.realtime = realtime
        self._it = None
        self._t0: tuple[int, float] | None = None

    def camera(self) -> CameraModel:
        return self.reader.manifest.camera

    def _open(self) -> None:
        self._it = self.reader.frames()

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        frame = next(self._it, None)
        if frame is not None and self.realtime:
            if self._t0 is None:
                self._t0 = (frame.t_ns, time.monotonic())
            due = self._t0[1] + (frame.t_ns - self._t0[0]) / 1e9
            time.sleep(max(0.0, due - time.monotonic()))
        return frame

    def _close(self) -> None:
        self._it = None
