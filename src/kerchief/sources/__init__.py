"""Frame sources: one base class, many cameras and files (see :class:`FrameSource`)."""

from kerchief.sources.base import FrameSource
from kerchief.sources.folder import ImageFolderSource

__all__ = ["FrameSource", "ImageFolderSource"]
