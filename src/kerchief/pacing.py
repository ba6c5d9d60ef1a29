"""The one replay pacer: items released on the wall clock at their recorded times.

``record`` (the twin in real time), ``live`` (the twin, a RealSense recording) and
``live --replay --speed`` all pace through :class:`Pacer`; the first item sets the origin.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable, Iterator

from kerchief.errors import ConfigError
from kerchief.types import Frame

_SLICE_S = 0.1  # a wait checks ``stop`` at least this often


class Pacer:
    """``wait(t_ns)`` returns when ``t_ns`` (ns on the recording's clock) comes due on the
    monotonic clock, ``speed`` times faster than recorded (0: never waits). A set ``stop``
    event ends a wait early."""

    def __init__(self, speed: float = 1.0, stop: threading.Event | None = None) -> None:
        if isinstance(speed, bool) or not (math.isfinite(speed) and speed >= 0):
            raise ConfigError(f"--speed must be >= 0 (0: as fast as possible), got {speed}")
        self.speed = float(speed)
        self.stop = stop
        self._origin: tuple[int, float] | None = None  # (t_ns, monotonic s) of the first item

    def wait(self, t_ns: int) -> None:
        if self.speed == 0:
            return
        if self._origin is None:
            self._origin = (int(t_ns), time.monotonic())
        due = self._origin[1] + (int(t_ns) - self._origin[0]) / 1e9 / self.speed
        while (left := due - time.monotonic()) > 0:
            if self.stop is None:
                time.sleep(left)
                return
            if self.stop.wait(min(left, _SLICE_S)):
                return


def paced(frames: Iterable[Frame], speed: float = 1.0) -> Iterator[Frame]:
    """Yield frames at their recorded pace (``t_ns``), ``speed`` times faster; 0 = no pacing."""
    pacer = Pacer(speed)
    for frame in frames:
        pacer.wait(frame.t_ns)
        yield frame
