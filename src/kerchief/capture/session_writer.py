"""Write a session folder as it is recorded (append-only, crash tolerant).

Layout (see docs/sessions.md)::

    session.json                 manifest (written first, atomically)
    frames/000000/000000_color.jpg, 000000_depth.png, ...   1000 frames per chunk folder
    frames.csv                   index,device_t_ns,host_t_ns,color_file,depth_file
    can.blf                      CAN traffic, a container at least every 0.5 s
    derived/                     computed results, written atomically by later stages

Each frame's image files are complete on disk before its index row is appended and
flushed, so after a crash the index only names frames that can be read.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import can
import cv2
import numpy as np

from kerchief.capture.can_io import CAN_LOG_NAME, DEFAULT_FLUSH_INTERVAL_S, CanLogWriter
from kerchief.capture.manifest import SessionManifest, write_manifest
from kerchief.errors import DataError, SessionError
from kerchief.types import Frame

INDEX_NAME = "frames.csv"
INDEX_COLUMNS = ("index", "device_t_ns", "host_t_ns", "color_file", "depth_file")
FRAMES_DIR = "frames"
DERIVED_DIR = "derived"
TRUTH_DIR = "truth"
FRAMES_PER_CHUNK = 1000


def color_params(color_format: str, jpeg_quality: int = 90, png_compression: int = 1) -> list:
    """OpenCV encoder parameters of a session's colour files."""
    if color_format == "jpg":
        return [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
    return [cv2.IMWRITE_PNG_COMPRESSION, png_compression]


def encode_color(color: np.ndarray, color_format: str, params: list) -> tuple[bool, np.ndarray]:
    """An RGB frame as the bytes of its colour file (OpenCV: ok flag, buffer)."""
    return cv2.imencode("." + color_format, cv2.cvtColor(color, cv2.COLOR_RGB2BGR), params)


def as_stored(color: np.ndarray, color_format: str = "jpg") -> np.ndarray:
    """An RGB frame as a reader decodes it after :class:`SessionWriter` (default settings)
    stored it: what ``kerchief process`` measures (JPEG is lossy)."""
    ok, buf = encode_color(color, color_format, color_params(color_format))
    if not ok:
        raise DataError("colour encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def frame_paths(index: int, color_format: str) -> tuple[str, str]:
    """Relative file names of one frame's color and depth images."""
    chunk = f"{FRAMES_DIR}/{index // FRAMES_PER_CHUNK:06d}"
    return f"{chunk}/{index:06d}_color.{color_format}", f"{chunk}/{index:06d}_depth.png"


def _write(path: Path, buf: np.ndarray) -> None:
    """Write an encoded image; a full disk is OSError ENOSPC (numpy's ``tofile`` says only
    "N requested and 0 written")."""
    with open(path, "wb") as f:
        f.write(buf.tobytes())


class SessionWriter:
    """Append frames and CAN messages to a new session folder.

    ``color`` of a frame is RGB uint8 (H, W, 3); ``depth`` is uint16 in units of the
    manifest's ``camera.depth_scale_m``. Use as a context manager; :meth:`close` writes
    the last CAN container.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        manifest: SessionManifest,
        *,
        overwrite: bool = False,
        jpeg_quality: int = 90,
        png_compression: int = 1,
        can_flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        with_can: bool = True,
    ) -> None:
        self.root = Path(out_dir)
        if self.root.exists() and not self.root.is_dir():
            raise SessionError(f"{self.root}: exists and is not a folder; choose another --out")
        if (self.root / "session.json").exists():
            if not overwrite:
                raise SessionError(f"{self.root}: already holds a session (choose another --out)")
        elif self.root.is_dir() and any(self.root.iterdir()):
            raise SessionError(
                f"{self.root}: not empty and not a session folder; its files are not "
                "overwritten (choose a new or empty --out)"
            )
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / DERIVED_DIR).mkdir(exist_ok=True)
        if manifest.created_ns == 0:
            manifest = manifest.model_copy(update={"created_ns": time.time_ns()})
        self.manifest = manifest
        write_manifest(self.root, manifest)
        self.color_format = manifest.camera.color_format
        self._color_params = color_params(self.color_format, jpeg_quality, png_compression)
        self._depth_params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression]
        self._index = open(self.root / INDEX_NAME, "w", encoding="utf-8", newline="")  # noqa: SIM115 (closed in close())
        self._index.write(",".join(INDEX_COLUMNS) + "\n")
        self._index.flush()
        self._made_chunks: set[int] = set()
        self.can_log = (
            CanLogWriter(self.root / CAN_LOG_NAME, flush_interval_s=can_flush_interval_s)
            if with_can
            else None
        )
        self.frames_written = 0
        self._next_index = 0
        self._closed = False

    def write_frame(
        self,
        color: np.ndarray,
        depth: np.ndarray,
        host_t_ns: int,
        device_t_ns: int | None = None,
        index: int | None = None,
    ) -> int:
        """Write one frame; returns its index. ``device_t_ns`` defaults to ``host_t_ns``."""
        if self._closed:
            raise SessionError(f"{self.root}: writer is closed")
        index = self._next_index if index is None else int(index)
        if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
            raise DataError(
                f"frame {index}: color must be uint8 (H, W, 3), got {color.dtype} {color.shape}"
            )
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise DataError(
                f"frame {index}: depth must be uint16 (H, W), got {depth.dtype} {depth.shape}"
            )
        color_rel, depth_rel = frame_paths(index, self.color_format)
        chunk = index // FRAMES_PER_CHUNK
        if chunk not in self._made_chunks:
            (self.root / color_rel).parent.mkdir(parents=True, exist_ok=True)
            self._made_chunks.add(chunk)
        ok_c, color_buf = encode_color(color, self.color_format, self._color_params)
        ok_d, depth_buf = cv2.imencode(".png", depth, self._depth_params)
        if not (ok_c and ok_d):
            raise DataError(f"frame {index}: image encoding failed")
        _write(self.root / color_rel, color_buf)
        _write(self.root / depth_rel, depth_buf)
        device = int(host_t_ns if device_t_ns is None else device_t_ns)
        self._index.write(f"{index},{device},{int(host_t_ns)},{color_rel},{depth_rel}\n")
        self._index.flush()
        self.frames_written += 1
        self._next_index = index + 1
        return index

    def add_frame(self, frame: Frame) -> int:
        return self.write_frame(
            frame.color, frame.depth, frame.t_ns, frame.device_t_ns, index=frame.index
        )

    def write_can(self, msg: can.Message) -> None:
        if self.can_log is None:
            raise SessionError(f"{self.root}: this writer was opened without CAN")
        self.can_log.write(msg)

    @property
    def can_messages_written(self) -> int:
        return 0 if self.can_log is None else self.can_log.count

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._index.close()
        if self.can_log is not None:
            self.can_log.close()

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
