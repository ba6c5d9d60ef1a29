"""Intel RealSense cameras, live or from recordings (.bag / .db3), through pyrealsense2.

pyrealsense2 is the optional extra ``realsense``; it is imported when a source is built,
never when kerchief is imported. Playback of a recording runs as fast as it can be read
(``set_real_time(False)``), so no frame is dropped for being late. pyrealsense2's
pipeline hands out framesets whose color may lag its depth by one frame; frames are
emitted only when depth and color timestamps agree within half a frame period.

Timestamps: ``device_t_ns`` is the frame's hardware timestamp; ``t_ns`` is the host
arrival time for a live camera and, for a recording (which keeps no host clock), the
device timestamp itself.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import numpy as np

from kerchief.capture.manifest import CameraModel, ExtrinsicsModel, IntrinsicsModel
from kerchief.capture.sources.base import FrameSource
from kerchief.errors import ConfigError, DataError, MissingDependencyError
from kerchief.types import Frame


def import_pyrealsense2():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise MissingDependencyError("pyrealsense2", "realsense", "RealSense cameras") from None
    return rs


def _intrinsics(profile) -> IntrinsicsModel:
    k = profile.as_video_stream_profile().get_intrinsics()
    return IntrinsicsModel(width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.ppx, cy=k.ppy)


class RealSenseSource(FrameSource):
    """``RealSenseSource()`` for the first live camera, ``RealSenseSource(file=...)`` to play back."""

    def __init__(
        self,
        file: str | os.PathLike | None = None,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
    ) -> None:
        super().__init__()
        self.rs = import_pyrealsense2()
        self.file = None if file is None else Path(file)
        if self.file is not None and not self.file.exists():
            raise DataError(f"{self.file}: RealSense recording not found")
        if self.file is not None and self.file.suffix.lower() not in (".bag", ".db3"):
            raise ConfigError(f"{self.file}: RealSense recordings are .bag or .db3 files")
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self._camera: CameraModel | None = None
        self._index = 0
        self._last_depth_number = None
        self._pending_depth = None
        self._pending_color = None

    def _open(self) -> None:
        rs = self.rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if self.file is not None:
            cfg.enable_device_from_file(str(self.file), repeat_playback=False)
        else:
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as err:
            where = self.file or "a live RealSense camera"
            raise DataError(f"cannot start {where}: {err}") from None
        device = profile.get_device()
        # keep both alive: when the playback device object is collected, playback stops
        self._profile, self._device = profile, device
        if self.file is not None:
            device.as_playback().set_real_time(False)
        depth_p = profile.get_stream(rs.stream.depth)
        color_p = profile.get_stream(rs.stream.color)
        try:
            ext = depth_p.get_extrinsics_to(color_p)
            rot = (
                np.array(ext.rotation, dtype=float).reshape(3, 3).T
            )  # column-major in librealsense
            extrinsics = ExtrinsicsModel(
                rotation=rot.tolist(), translation_m=[float(v) for v in ext.translation]
            )
        except RuntimeError:  # recordings made without a calibration carry none
            extrinsics = ExtrinsicsModel()
        info = rs.camera_info
        self._camera = CameraModel(
            model=device.get_info(info.name) if device.supports(info.name) else "RealSense",
            serial=device.get_info(info.serial_number)
            if device.supports(info.serial_number)
            else "",
            fps=float(color_p.fps()),
            color=_intrinsics(color_p),
            depth=_intrinsics(depth_p),
            depth_scale_m=float(device.first_depth_sensor().get_depth_scale()),
            depth_to_color=extrinsics,
        )
        self._half_period_ms = 500.0 / float(color_p.fps())

    def camera(self) -> CameraModel:
        self._require_open()
        return self._camera

    def _wait(self, timeout_s: float | None):
        if self.file is None:
            ms = 5000 if timeout_s is None else max(1, int(timeout_s * 1000))
            ok, frames = self._pipe.try_wait_for_frames(ms)
            return frames if ok else None
        # playback: poll in short steps and stop as soon as the file has been played out
        playback = self._device.as_playback()
        while True:
            ok, frames = self._pipe.try_wait_for_frames(100)
            if ok:
                return frames
            if playback.current_status() == self.rs.playback_status.stopped:
                return None

    def _pair(self, frames) -> Frame | None:
        d, c = frames.get_depth_frame(), frames.get_color_frame()
        if not d or not c:
            return None
        number = d.get_frame_number()
        if number == self._last_depth_number:
            return None
        if abs(d.get_timestamp() - c.get_timestamp()) > self._half_period_ms:
            return None
        self._last_depth_number = number
        host_ns = time.time_ns()
        device_ns = int(round(d.get_timestamp() * 1e6))
        frame = Frame(
            index=self._index,
            t_ns=device_ns if self.file is not None else host_ns,
            color=np.array(c.get_data(), dtype=np.uint8, copy=True),
            depth=np.array(d.get_data(), dtype=np.uint16, copy=True),
            device_t_ns=device_ns,
        )
        self._index += 1
        return frame

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            left = None if deadline is None else max(0.001, deadline - time.monotonic())
            frames = self._wait(left)
            if frames is None:
                return None  # end of a recording, or no frame in time
            frame = self._pair(frames)
            if frame is not None:
                return frame

    def read_latest(self, timeout_s: float | None = None) -> Frame | None:
        self._require_open()
        if self.file is not None:
            return self.read(timeout_s)
        newest = None
        while frames := self._pipe.poll_for_frames():  # drain the queue, keep the newest pair
            newest = self._pair(frames) or newest
        return newest if newest is not None else self.read(timeout_s)

    def _close(self) -> None:
        with contextlib.suppress(RuntimeError):  # already stopped at end of playback
            self._pipe.stop()
