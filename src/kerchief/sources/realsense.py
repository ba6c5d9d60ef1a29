"""Intel RealSense cameras, live or from recordings (.bag / .db3), through pyrealsense2.

pyrealsense2 is the optional extra ``realsense``; it is imported when a source is built,
never when kerchief is imported. A recording is played by loading it as a device with
real time switched off before its sensors start, so no frame is dropped however busy the
machine; its depth and colour frames come through one queue in file order and are paired
by timestamp (:mod:`kerchief.sources.pairing`): within ``max_pair_gap_ms``,
by default half the slower stream's period. Streams may differ in frame rate, resolution
and colour format (RGB8, BGR8, RGBA8, BGRA8, Y8, YUYV, UYVY: converted to RGB); depth is
Z16 in the device's depth units (``depth_scale_m``). A recording that gives no pair at
all is a :class:`~kerchief.errors.DataError` when the source opens; every other frame
left out is counted in ``problems``. A live camera goes through ``rs.pipeline``; a
frameset whose colour and depth lie further apart than the tolerance is skipped and
counted the same way.

The manifest's camera (:meth:`RealSenseSource.camera`) holds both sensors' intrinsics,
the depth-to-colour extrinsics and the depth scale as the device reports them; stored
depth is the depth sensor's own (``depth_registered`` False). ``fps`` is the slower
stream's rate, the rate at which pairs can come.

Timestamps: ``device_t_ns`` is the depth frame's hardware timestamp; ``t_ns`` is the host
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
from kerchief.capture.problems import Problems
from kerchief.errors import ConfigError, DataError, MissingDependencyError
from kerchief.fileio.safe_io import check_regular, escaped
from kerchief.sources.base import FrameSource
from kerchief.sources.color_formats import (
    BYTES_PER_PIXEL,
    SUPPORTED_COLOR_FORMATS,
    to_rgb,
)
from kerchief.sources.pairing import COLOR, DEPTH, StreamPairer, pair_tolerance_ms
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


def _format_name(profile) -> str:
    return str(profile.format()).rsplit(".", 1)[-1]


def _check_recording_path(path: Path) -> None:
    if not path.exists():
        raise DataError(f"{path}: RealSense recording not found")
    if path.suffix.lower() not in (".bag", ".db3"):
        raise ConfigError(f"{path}: RealSense recordings are .bag or .db3 files")
    why = check_regular(path, "RealSense recording")
    if why:  # a FIFO would block librealsense forever, /dev/zero fill memory
        raise DataError(f"{escaped(str(path))}: {why}")


class RealSenseSource(FrameSource):
    """``RealSenseSource()`` for the first live camera, ``RealSenseSource(file=...)`` to play back.

    ``width``/``height``/``fps`` choose the live colour stream, ``depth_width``/
    ``depth_height``/``depth_fps`` the live depth stream (default: the same).
    ``max_pair_gap_ms`` overrides the pairing tolerance (live and recordings).
    """

    def __init__(
        self,
        file: str | os.PathLike | None = None,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        max_pair_gap_ms: float | None = None,
        depth_width: int | None = None,
        depth_height: int | None = None,
        depth_fps: int | None = None,
        playback: str | os.PathLike | None = None,
        depth_units_m: float | None = None,
        exposure_us: float | None = None,
    ) -> None:
        """``depth_units_m``, ``exposure_us`` (a live camera; None: the device's own, auto
        exposure): set on the depth and colour sensors before streaming starts."""
        super().__init__()
        if playback is not None and file is not None:
            raise ConfigError("give a recording as file (imports) or playback (live), not both")
        self.playback = None if playback is None else Path(playback)
        if self.playback is not None:
            _check_recording_path(self.playback)
        # the user's path is checked before the optional package: a typo is the first thing to say
        self.file = None if file is None else Path(file)
        if self.file is not None:
            _check_recording_path(self.file)
        if max_pair_gap_ms is not None:
            pair_tolerance_ms(1.0, 1.0, max_pair_gap_ms)  # checks it before any device opens
        self.rs = import_pyrealsense2()
        if self.file is not None or self.playback is not None:
            from kerchief.sources.realsense_probe import probe_recording

            probe_recording(self.file or self.playback)
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.depth_size = (depth_width or width, depth_height or height)
        self.depth_fps = depth_fps or fps
        self.max_pair_gap_ms = max_pair_gap_ms
        recording = self.file if self.file is not None else self.playback
        if recording is not None and (depth_units_m is not None or exposure_us is not None):
            raise ConfigError(f"{recording}: depth units and exposure are a live camera's settings")
        self.depth_units_m, self.exposure_us = depth_units_m, exposure_us
        self.problems = Problems()
        self.tolerance_ms = float("nan")
        self._camera: CameraModel | None = None
        self._index = 0
        self._last_depth_number = None
        self._pairer: StreamPairer | None = None
        self._first: Frame | None = None
        self._ended = False
        # live: depth frames the camera numbered but no caller got (librealsense queue
        # overflow, a frameset skipped, or drained by read_latest)
        self.dropped_frames = 0

    def _open(self) -> None:
        if self.file is not None:
            self._open_file()
        else:
            self._open_live()

    def _open_live(self) -> None:
        rs = self.rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if self.playback is not None:
            # a recording played as the device: the streams it holds, in real time, frames
            # dropped when the reader falls behind exactly as with a camera
            cfg.enable_device_from_file(str(self.playback), repeat_playback=False)
            cfg.enable_stream(rs.stream.depth)
            cfg.enable_stream(rs.stream.color)
        else:
            if self.serial:
                cfg.enable_device(self.serial)
            dw, dh = self.depth_size
            cfg.enable_stream(rs.stream.depth, dw, dh, rs.format.z16, self.depth_fps)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        what = (
            f"RealSense recording {self.playback}" if self.playback else "a live RealSense camera"
        )
        try:
            if self.depth_units_m is not None or self.exposure_us is not None:
                self._set_options(cfg.resolve(rs.pipeline_wrapper(self._pipe)).get_device())
            profile = self._pipe.start(cfg)
        except RuntimeError as err:
            raise DataError(f"cannot start {what}: {err}") from None
        self._device = profile.get_device()
        self._paused = False
        if self.playback is not None:
            # held until the first read: frames the file plays while the caller is still
            # setting up would be lost before anyone could read them
            self._device.as_playback().set_real_time(True)
            self._device.as_playback().pause()
            self._paused = True
        self._describe(profile.get_stream(rs.stream.depth), profile.get_stream(rs.stream.color))

    def _set_options(self, device) -> None:
        """The rig's depth units and colour exposure, on the sensors before they stream."""
        rs = self.rs
        if self.depth_units_m is not None:
            device.first_depth_sensor().set_option(rs.option.depth_units, self.depth_units_m)
        if self.exposure_us is not None:
            color = device.first_color_sensor()
            color.set_option(rs.option.enable_auto_exposure, 0)
            # the D4xx colour sensor counts exposure in 100 us (librealsense issue #8243)
            color.set_option(rs.option.exposure, max(1.0, round(self.exposure_us / 100.0)))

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
        chosen = {}  # stream type -> (sensor, profile): the first of each kind
        for sensor in self._device.query_sensors():
            for prof in sensor.get_stream_profiles():
                if prof.stream_type() in (rs.stream.depth, rs.stream.color):
                    chosen.setdefault(prof.stream_type(), (sensor, prof))
        if rs.stream.depth not in chosen or rs.stream.color not in chosen:
            raise DataError(f"{self.file}: a recording with both depth and color is needed")
        depth_p, color_p = chosen[rs.stream.depth][1], chosen[rs.stream.color][1]
        self._describe(depth_p, color_p)
        # one queue for both streams, read in file order: a blocking (non-real-time) queue
        # per stream could stall playback while the reader waits on the other one
        self._queue = rs.frame_queue(PLAYBACK_QUEUE_FRAMES, keep_frames=True)
        by_sensor: dict[int, tuple] = {}
        for sensor, prof in chosen.values():
            by_sensor.setdefault(id(sensor), (sensor, []))[1].append(prof)
        self._sensors = [s for s, _ in by_sensor.values()]
        for sensor, profs in by_sensor.values():
            sensor.open(profs)
        # playback runs from the first start: paused, no sensor misses the file's first frames
        self._playback.pause()
        for sensor in self._sensors:
            sensor.start(self._queue)
        self._playback.resume()
        self._pairer = StreamPairer(
            self.tolerance_ms,
            color_p.fps(),
            depth_p.fps(),
            self.problems,
            source=str(self.file),
        )
        self._first = self._read_file()
        if self._first is None:
            message = self._pairer.no_pair_message()
            self._close()
            raise DataError(message)

    def _describe(self, depth_p, color_p) -> None:
        rs, device = self.rs, self._device
        self._color_fmt = _format_name(color_p)
        if self._color_fmt not in SUPPORTED_COLOR_FORMATS:
            raise DataError(
                f"{self.file or 'camera'}: colour format {self._color_fmt} is not supported "
                f"(use one of {', '.join(SUPPORTED_COLOR_FORMATS)})"
            )
        if _format_name(depth_p) != "z16":
            raise DataError(f"{self.file or 'camera'}: depth must be z16, got {depth_p.format()}")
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

        color_fps, depth_fps = float(color_p.fps()), float(depth_p.fps())
        self.tolerance_ms = pair_tolerance_ms(color_fps, depth_fps, self.max_pair_gap_ms)
        self._color_k, self._depth_k = _intrinsics(color_p), _intrinsics(depth_p)
        self._camera = CameraModel(
            model=get(info.name, "RealSense"),
            serial=get(info.serial_number, ""),
            fps=min(color_fps, depth_fps),
            color=self._color_k,
            depth=self._depth_k,
            depth_scale_m=float(device.first_depth_sensor().get_depth_scale()),
            depth_to_color=extrinsics,
            depth_registered=False,
        )

    def camera(self) -> CameraModel:
        self._require_open()
        return self._camera

    def _frame(self, color_data, depth_data, depth_t_ms: float, host_ns: int | None) -> Frame:
        c, d = self._color_k, self._depth_k
        device_ns = int(round(depth_t_ms * 1e6))
        frame = Frame(
            index=self._index,
            t_ns=device_ns if host_ns is None else host_ns,
            color=to_rgb(color_data, self._color_fmt, c.width, c.height),
            depth=np.array(depth_data, dtype=np.uint16, copy=True).reshape(d.height, d.width),
            device_t_ns=device_ns,
        )
        self._index += 1
        return frame

    # --- recordings -------------------------------------------------------------------

    def _pull(self) -> None:
        """Move the next frame of the recording into the pairer, or mark the end."""
        rs = self.rs
        ok, f = self._queue.try_wait_for_frame(100)
        if not ok:
            if self._playback.current_status() == rs.playback_status.stopped:
                while True:  # anything still in the queue
                    ok, f = self._queue.try_wait_for_frame(1)
                    if not ok:
                        break
                    self._push(f)
                self._pairer.end()
                self._ended = True
            return
        self._push(f)

    def _push(self, f) -> None:
        kind = f.get_profile().stream_type()
        if kind not in (self.rs.stream.depth, self.rs.stream.color):
            return
        stream = DEPTH if kind == self.rs.stream.depth else COLOR
        k = self._depth_k if stream == DEPTH else self._color_k
        data = np.array(f.get_data(), copy=True)  # the rs frame goes back to its pool
        bpp = 2 if stream == DEPTH else BYTES_PER_PIXEL[self._color_fmt]
        if data.nbytes != k.width * k.height * bpp:
            self.problems.add(
                "corrupt_frame",
                f"{self.file}: {stream} frame {f.get_frame_number()} has {data.nbytes} bytes, "
                f"a {k.width}x{k.height} frame {k.width * k.height * bpp}; skipped",
            )
            return
        self._pairer.push(stream, f.get_timestamp(), f.get_frame_number(), data)

    def _read_file(self) -> Frame | None:
        while True:
            pair = self._pairer.pop()
            if pair is not None:
                color_data, depth_data, _, depth_t_ms = pair
                return self._frame(color_data, depth_data, depth_t_ms, None)
            if self._ended:
                return None
            self._pull()

    # --- live -------------------------------------------------------------------------

    def _pair(self, frames) -> Frame | None:
        """A Frame if the set's depth and colour belong together and its depth is new."""
        d, c = frames.get_depth_frame(), frames.get_color_frame()
        if not d or not c:
            self.problems.add("incomplete_frameset", "camera: a frameset lacked depth or colour")
            return None
        number = d.get_frame_number()
        if number == self._last_depth_number:
            return None  # the syncer repeats a depth frame already used: nothing is lost
        gap_ms = abs(d.get_timestamp() - c.get_timestamp())
        if gap_ms > self.tolerance_ms:
            self.problems.add(
                "unpaired_depth",
                f"camera: depth frame {number} is {gap_ms:.1f} ms from its colour frame "
                f"(tolerance {self.tolerance_ms:.1f} ms); skipped",
            )
            return None
        last = self._last_depth_number
        if last is not None and number > last + 1:
            self.dropped_frames += number - last - 1
            self.problems.add(
                "dropped_frame", f"camera: depth frames {last + 1}..{number - 1} never arrived"
            )
        self._last_depth_number = number
        return self._frame(
            np.asanyarray(c.get_data()), np.asanyarray(d.get_data()), d.get_timestamp(),
            time.time_ns(),
        )  # fmt: skip

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        if self.file is not None:
            if self._first is not None:
                first, self._first = self._first, None
                return first
            return self._read_file()
        self._resume()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            ms = 5000 if deadline is None else max(1, int((deadline - time.monotonic()) * 1000))
            ok, frames = self._pipe.try_wait_for_frames(ms)
            if not ok:
                return None  # no frame in time (a played-back recording: its end)
            frame = self._pair(frames)
            if frame is not None:
                return frame

    def read_latest(self, timeout_s: float | None = None) -> Frame | None:
        self._require_open()
        if self.file is not None:
            return self.read(timeout_s)
        self._resume()
        newest = None
        while frames := self._pipe.poll_for_frames():  # drain the queue, keep the newest pair
            pair = self._pair(frames)
            if pair is not None and newest is not None:
                self.dropped_frames += 1
                self.problems.add("dropped_frame", f"camera: frame at {newest.device_t_ns} ns "
                                  "replaced by a newer one before it was read")  # fmt: skip
            newest = pair or newest
        return newest if newest is not None else self.read(timeout_s)

    def _resume(self) -> None:
        if self._paused:
            self._paused = False
            self._device.as_playback().resume()

    def _close(self) -> None:
        if self.file is None:
            with contextlib.suppress(RuntimeError, AttributeError):
                self._pipe.stop()
            return
        for sensor in getattr(self, "_sensors", []):
            with contextlib.suppress(RuntimeError):
                sensor.stop()
            with contextlib.suppress(RuntimeError):
                sensor.close()
        self._sensors = []
        self._first = None
