"""Video streams of an export, written with PyAV: RGB colour and 12-bit quantized depth.

Frame ``i`` gets presentation time ``i / fps`` exactly (pts = i in a 1/fps time base),
which is what LeRobot's decoders look up (``timestamp = frame_index / fps``, 1e-4 s
tolerance). Depth follows LeRobot's depth-video convention: depth in millimetres,
log-quantized to 12-bit codes between 0.01 m and 10 m (shift 3.5 m), HEVC gray12le
lossless, so ``LeRobotDataset`` dequantizes it back to millimetres.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import av
import numpy as np

from kerchief.datasets.lerobot_format import (
    DEPTH_CODEC,
    DEPTH_MAX_M,
    DEPTH_MIN_M,
    DEPTH_SHIFT_M,
    VideoCodec,
)
from kerchief.errors import ConfigError

DEPTH_QMAX = 4095  # 12-bit codes


@contextmanager
def _scheduling_kept() -> Iterator[None]:
    """Undo a scheduling change the encoder makes to the calling thread.

    SVT-AV1 run as root switches the thread that starts it to SCHED_FIFO priority 99; left so,
    any busy loop in that thread (or its children, which inherit it) starves the machine, and a
    thread waiting on a normal-priority one never runs on a small machine.
    """
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
            os.sched_setscheduler(0, policy, param)


def quantize_depth_mm(depth_mm: np.ndarray) -> np.ndarray:
    """Millimetre depth -> 12-bit log codes (0 for anything at or below 0.01 m)."""
    shift = DEPTH_SHIFT_M * 1000.0
    lo = math.log(DEPTH_MIN_M * 1000.0 + shift)
    hi = math.log(DEPTH_MAX_M * 1000.0 + shift)
    norm = (np.log(depth_mm.astype(np.float32) + np.float32(shift)) - lo) / (hi - lo)
    return np.rint(norm * DEPTH_QMAX).clip(0, DEPTH_QMAX).astype(np.uint16)


def dequantize_depth_mm(codes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quantize_depth_mm` (float32 millimetres, clipped to the range)."""
    shift = DEPTH_SHIFT_M * 1000.0
    lo = math.log(DEPTH_MIN_M * 1000.0 + shift)
    hi = math.log(DEPTH_MAX_M * 1000.0 + shift)
    mm = np.exp(codes.astype(np.float64) * (hi - lo) / DEPTH_QMAX + lo) - shift
    return np.clip(mm, DEPTH_MIN_M * 1000.0, DEPTH_MAX_M * 1000.0).astype(np.float32)


def check_encoder(name: str) -> None:
    """Fail early, with a way out, when this PyAV build lacks an encoder."""
    try:
        av.codec.Codec(name, "w")
    except Exception:  # PyAV raises UnknownCodecError (a ValueError) or FFmpegError
        raise ConfigError(
            f"this PyAV/FFmpeg build has no {name} video encoder "
            "(PyAV's PyPI wheels include libsvtav1, libx264 and libx265; try --codec h264)"
        ) from None


class VideoStreamWriter:
    """Encode frames into one MP4 file; :meth:`close` returns the duration in seconds."""

    def __init__(
        self,
        path: str | os.PathLike,
        codec: VideoCodec,
        width: int,
        height: int,
        fps: int,
        threads: int | None = None,
    ) -> None:
        check_encoder(codec.encoder)
        # SVT-AV1 prints its whole configuration per file unless told to log errors only.
        os.environ.setdefault("SVT_LOG", "1")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.codec = codec
        self.fps = int(fps)
        self.width, self.height = int(width), int(height)
        opts = codec.options()
        if threads is not None and codec.encoder == "libx264":
            opts["threads"] = str(threads)
        self._container = av.open(str(self.path), "w")
        with _scheduling_kept():
            self._stream = self._container.add_stream(codec.encoder, rate=self.fps, options=opts)
        self._stream.width = self.width
        self._stream.height = self.height
        self._stream.pix_fmt = codec.pix_fmt
        self.frames = 0
        self._closed = False

    def _encode(self, frame: av.VideoFrame) -> None:
        frame.pts = self.frames  # codec time base is 1/fps: pts i <=> i / fps seconds
        with _scheduling_kept():
            packets = self._stream.encode(frame)
        for packet in packets:
            self._container.mux(packet)
        self.frames += 1

    def write_rgb(self, rgb: np.ndarray) -> None:
        self._check(rgb.shape[:2])
        self._encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24"))

    def write_depth_mm(self, depth_mm: np.ndarray) -> None:
        if self.codec.pix_fmt != DEPTH_CODEC.pix_fmt:
            raise ValueError("write_depth_mm needs a gray12le depth stream")
        self._check(depth_mm.shape[:2])
        codes = quantize_depth_mm(depth_mm)
        self._encode(av.VideoFrame.from_ndarray(codes, format="gray12le"))

    def _check(self, hw: tuple[int, ...]) -> None:
        if tuple(hw) != (self.height, self.width):
            raise ValueError(f"frame is {hw}, the video is {(self.height, self.width)}")

    def close(self) -> float:
        if not self._closed:
            self._closed = True
            with _scheduling_kept():
                for packet in self._stream.encode():
                    self._container.mux(packet)
                self._container.close()
        return self.frames / self.fps

    def abort(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                with _scheduling_kept():
                    self._container.close()
            finally:
                self.path.unlink(missing_ok=True)


def decode_video(path: str | os.PathLike, depth: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """All frames of a video and their timestamps in seconds (for tests and checks)."""
    frames, times = [], []
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        for f in c.decode(stream):
            frames.append(f.to_ndarray(format="gray12le" if depth else "rgb24"))
            times.append(float(f.pts * stream.time_base))
    return np.stack(frames), np.asarray(times)
