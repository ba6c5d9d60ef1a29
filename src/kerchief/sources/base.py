"""The one interface every camera and file source implements.

``read()`` blocks for the next frame in order (replay, batch); ``read_latest()`` returns
the newest frame available and drops older ones (live dashboards that must not lag).
Both return ``None`` at the end of the stream. Frames carry RGB uint8 color, uint16
depth in units of ``camera().depth_scale_m``, ``t_ns`` on the host clock and
``device_t_ns`` on the camera's clock.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator

from kerchief.capture.manifest import CameraModel
from kerchief.errors import SessionError
from kerchief.types import Frame


class FrameSource(ABC):
    def __init__(self) -> None:
        self._opened = False

    def open(self) -> FrameSource:
        if not self._opened:
            self._open()
            self._opened = True
        return self

    def close(self) -> None:
        if self._opened:
            self._close()
            self._opened = False

    def read(self, timeout_s: float | None = None) -> Frame | None:
        """Next frame in order, waiting up to ``timeout_s`` (None: as long as it takes)."""
        self._require_open()
        return self._read_next(timeout_s)

    def read_latest(self, timeout_s: float | None = None) -> Frame | None:
        """Newest available frame; file sources have no backlog, so this is ``read``."""
        return self.read(timeout_s)

    @abstractmethod
    def camera(self) -> CameraModel:
        """The camera description for a session manifest (valid after ``open``)."""

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _read_next(self, timeout_s: float | None) -> Frame | None: ...

    def _close(self) -> None:  # noqa: B027 - most sources have nothing to release
        pass

    def _require_open(self) -> None:
        if not self._opened:
            raise SessionError(f"{type(self).__name__} is not open (use open() or 'with')")

    def __enter__(self) -> FrameSource:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        self.open()
        while (frame := self.read()) is not None:
            yield frame
