"""Frame sources: one base class, many cameras and files (see :class:`FrameSource`)."""

from kerchief.capture.sources.base import FrameSource
from kerchief.capture.sources.folder import ImageFolderSource
from kerchief.capture.sources.replay import SessionReplaySource

__all__ = ["FrameSource", "ImageFolderSource", "SessionReplaySource"]
