"""The synthetic twin as a frame source: frames as the camera delivered them (dropped ones
skipped); the step behind the last frame (truth, CAN traffic) is in ``last_step``."""

from __future__ import annotations

from kerchief.capture.manifest import CameraModel
from kerchief.sources.base import FrameSource
from kerchief.types import Frame


class TwinSource(FrameSource):
    def __init__(
        self, strategy="accel", duration_s: float = 3.0, seed: int = 0, config=None
    ) -> None:
        super().__init__()
        from kerchief.twin.run import TwinRun

        self.run = TwinRun(strategy, duration_s, seed, config)
        self.last_step = None
        self._steps = None

    def camera(self) -> CameraModel:
        return self.run.camera

    def _open(self) -> None:
        self._steps = self.run.steps()

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        for step in self._steps:
            self.last_step = step
            if step.frame is not None:
                return step.frame
        return None

    def _close(self) -> None:
        if self._steps is not None:
            self._steps.close()
            self._steps = None
