"""Intel RealSense cameras, live or from recordings (.bag / .db3), through pyrealsense2.

pyrealsense2 is the optional extra ``realsense``; it is imported when a source is built,
never when kerchief is imported. A recording is played by loading it as a device with
real time switched off before its sensors start, so no frame is dropped however busy the
machine; depth and color arrive separately and are paired when their timestamps agree
within half a frame period. A live camera goes through ``rs.pipeline`` (framesets whose
color may lag by one frame are skipped the same way).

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

PLAYBACK_QUEUE_FRAMES = 64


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
        # the user's path is checked before the optional package: a typo is the first thing to say
        self.file = None if file is None else Path(file)
        if self.file is not None and not self.file.exists():
            raise DataError(f"{self.file}: RealSense recording not found")
        if self.file is not None and self.file.suffix.lower() not in (".bag", ".db3"):
            raise ConfigError(f"{self.file}: RealSense recordings are .bag or .db3 files")
        self.rs = import_pyrealsense2()
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self._camera: CameraModel | None = None
        self._index = 0
        self._last_depth_number = None
        self._pending_color = None

    def _open(self) -> None:
        if self.file is not None:
            self._open_file()
        else:
            self._open_live()

    def _open_live(self) -> None:
        rs = self.rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as err:
            raise DataError(f"cannot start a live RealSense camera: {err}") from None
        self._device = profile.get_device()
        self._describe(profile.get_stream(rs.stream.depth), profile.get_stream(rs.stream.color))

    def _open_file(self) -> None:
        # Not through rs.pipeline: it starts playback in real time and set_real_time(False)
        # comes too late, so a busy machine loses frames. Loading the device directly lets
        # real time be switched off before any sensor starts.
        rs = self.rs
        try:
            self._ctx = rs.context()
            self._device = self._ctx.load_device(str(self.file))
        except RuntimeError as err:
            raise DataError(f"cannot open RealSense recording {self.file}: {err}") from None
        self._playback = self._device.as_playback()
        self._playback.set_real_time(False)
        self._sensors = list(self._device.query_sensors())
        profiles = {}
        for sensor in self._sensors:
            for prof in sensor.get_stream_profiles():
                profiles.setdefault(prof.stream_type(), prof)
        if rs.stream.depth not in profiles or rs.stream.color not in profiles:
            raise DataError(f"{self.file}: a recording with both depth and color is needed")
        # one queue per stream: playback may run one sensor well ahead of the other
        self._queues = {}
        for sensor in self._sensors:
            sensor.open(sensor.get_stream_profiles())
        for sensor in self._sensors:
            kind = sensor.get_stream_profiles()[0].stream_type()
            self._queues[kind] = rs.frame_queue(PLAYBACK_QUEUE_FRAMES, keep_frames=True)
            sensor.start(self._queues[kind])
        self._describe(profiles[rs.stream.depth], profiles[rs.stream.color])

    def _describe(self, depth_p, color_p) -> None:
        rs, device = self.rs, self._device
        try:
            ext = depth_p.get_extrinsics_to(color_p)
            rot = np.array(ext.rotation, dtype=float).reshape(3, 3).T  # column-major
            extrinsics = ExtrinsicsModel(
                rotation=rot.tolist(), translation_m=[float(v) for v in ext.translation]
            )
        except RuntimeError:  # recordings made without a calibration carry none
            extrinsics = ExtrinsicsModel()
        info = rs.camera_info

        def get(field, default):
            try:
                return device.get_info(field) if device.supports(field) else default
            except RuntimeError:
                return default

        self._camera = CameraModel(
            model=get(info.name, "RealSense"),
            serial=get(info.serial_number, ""),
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

    def _emit(self, d, c) -> Frame | None:
        """A Frame if depth ``d`` and color ``c`` belong together and ``d`` is new."""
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

    def _pair(self, frames) -> Frame | None:
        return self._emit(frames.get_depth_frame(), frames.get_color_frame())

    def _next_of(self, stream):
        """Next frame of one stream of the recording, None once it has been played out."""
        q = self._queues[stream]
        while True:
            ok, f = q.try_wait_for_frame(100)
            if ok:
                return f
            if self._playback.current_status() == self.rs.playback_status.stopped:
                ok, f = q.try_wait_for_frame(1)  # anything left behind
                return f if ok else None

    def _read_file(self) -> Frame | None:
        rs = self.rs
        half = self._half_period_ms
        while True:
            d = self._next_of(rs.stream.depth)
            if d is None:
                return None
            while True:
                c = self._pending_color or self._next_of(rs.stream.color)
                self._pending_color = None
                if c is None:
                    return None
                if c.get_timestamp() < d.get_timestamp() - half:
                    continue  # a color frame without depth: skip it
                if c.get_timestamp() > d.get_timestamp() + half:
                    self._pending_color = c  # a depth frame without color: next depth
                    break
                frame = self._emit(d, c)
                if frame is not None:
                    return frame
                break

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        if self.file is not None:
            return self._read_file()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            ms = 5000 if deadline is None else max(1, int((deadline - time.monotonic()) * 1000))
            ok, frames = self._pipe.try_wait_for_frames(ms)
            if not ok:
                return None  # no frame in time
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
        if self.file is None:
            with contextlib.suppress(RuntimeError):
                self._pipe.stop()
            return
        for sensor in self._sensors:
            with contextlib.suppress(RuntimeError):
                sensor.stop()
            with contextlib.suppress(RuntimeError):
                sensor.close()
        self._pending_color = None
