"""Write a RealSense recording without a camera, through pyrealsense2's software device.

Used to make test recordings and to turn other RGB-D data into files any RealSense tool
plays: depth and colour are two sensors, each with its own intrinsics, pixel format,
frame rate and timestamps, linked by depth-to-colour extrinsics and carrying the depth
units as the depth sensor's read-only ``depth_units`` option, as a camera records them.
pyrealsense2 2.58+ records ROS 2 ``.db3`` files only.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kerchief.capture.manifest import ExtrinsicsModel, IntrinsicsModel
from kerchief.errors import ConfigError
from kerchief.sources.color_formats import BYTES_PER_PIXEL
from kerchief.sources.realsense import import_pyrealsense2


@dataclass(frozen=True)
class StreamSpec:
    """One recorded stream: intrinsics, pixel format (``rs.format`` name) and frame rate."""

    intrinsics: IntrinsicsModel
    fmt: str
    fps: int = 30


def _rs_intrinsics(rs, k: IntrinsicsModel):
    i = rs.intrinsics()
    i.width, i.height = k.width, k.height
    i.fx, i.fy, i.ppx, i.ppy = k.fx, k.fy, k.cx, k.cy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _rs_extrinsics(rs, ext: ExtrinsicsModel):
    e = rs.extrinsics()
    # librealsense stores the rotation column-major: the transpose, flattened row by row
    e.rotation = [float(x) for x in np.asarray(ext.rotation, dtype=float).T.reshape(-1)]
    e.translation = [float(x) for x in ext.translation_m]
    return e


def _bpp(spec: StreamSpec, is_depth: bool) -> int:
    if is_depth:
        if spec.fmt != "z16":
            raise ConfigError(f"depth streams are written as z16, got {spec.fmt!r}")
        return 2
    if spec.fmt not in BYTES_PER_PIXEL:
        raise ConfigError(
            f"colour format {spec.fmt!r} unknown; use one of {', '.join(BYTES_PER_PIXEL)}"
        )
    return BYTES_PER_PIXEL[spec.fmt]


def write_stream_recording(
    path: str | os.PathLike,
    color_frames: Iterable[tuple[np.ndarray, float]],
    depth_frames: Iterable[tuple[np.ndarray, float]],
    color: StreamSpec,
    depth: StreamSpec,
    depth_scale_m: float,
    depth_to_color: ExtrinsicsModel | None = None,
    device_name: str = "kerchief software camera",
    serial: str = "",
) -> Path:
    """Record two streams of (pixels, hardware timestamp ms) to ``path`` (a ``.db3`` file).

    Colour pixels are the raw bytes of ``color.fmt`` (for YUYV an (h, w, 2) or (h, w*2)
    uint8 array), depth is uint16 in units of ``depth_scale_m``. Frames of both streams
    are written in timestamp order. ``depth_to_color`` defaults to identity.
    """
    rs = import_pyrealsense2()
    path = Path(path)
    if path.suffix != ".db3":
        raise ConfigError(f"{path}: pyrealsense2 records .db3 files only")
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, device_name)
    if serial:
        dev.register_info(rs.camera_info.serial_number, serial)
    depth_sensor, color_sensor = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")
    profiles, bpps = [], []
    for uid, (kind, spec, is_depth) in enumerate(
        [(rs.stream.depth, depth, True), (rs.stream.color, color, False)]
    ):
        bpp = _bpp(spec, is_depth)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height = spec.intrinsics.width, spec.intrinsics.height
        vs.fps, vs.bpp, vs.fmt = int(spec.fps), bpp, getattr(rs.format, spec.fmt)
        vs.intrinsics = _rs_intrinsics(rs, spec.intrinsics)
        sensor = depth_sensor if is_depth else color_sensor
        profiles.append(sensor.add_video_stream(vs))
        bpps.append(bpp)
    depth_profile, color_profile = profiles
    depth_sensor.add_read_only_option(rs.option.depth_units, float(depth_scale_m))
    ext = depth_to_color if depth_to_color is not None else ExtrinsicsModel()
    depth_profile.register_extrinsics_to(color_profile, _rs_extrinsics(rs, ext))
    recorder = rs.recorder(str(path), dev)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    queue = rs.frame_queue(16)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    events = [(float(t), 0, n, px) for n, (px, t) in enumerate(depth_frames)]
    events += [(float(t), 1, n, px) for n, (px, t) in enumerate(color_frames)]
    events.sort(key=lambda e: (e[0], e[1]))
    sensors = (depth_sensor, color_sensor)
    for t_ms, which, number, pixels in events:
        spec, bpp = (depth, color)[which], bpps[which]
        dtype = np.uint16 if which == 0 else np.uint8
        data = np.ascontiguousarray(pixels, dtype)
        expected = spec.intrinsics.width * spec.intrinsics.height * bpp
        if data.nbytes != expected:
            raise ConfigError(
                f"{('depth', 'colour')[which]} frame {number}: {data.nbytes} bytes, "
                f"a {spec.intrinsics.width}x{spec.intrinsics.height} {spec.fmt} frame has "
                f"{expected}"
            )
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride = data, bpp, bpp * spec.intrinsics.width
        f.timestamp, f.frame_number = t_ms, number
        f.domain = rs.timestamp_domain.hardware_clock
        f.profile = profiles[which].as_video_stream_profile()
        sensors[which].on_video_frame(f)
        while queue.poll_for_frame():  # keep the queue from filling up
            pass
    for s in sensors:
        s.stop()
        s.close()
    del recorder  # the file is finalised when the recorder is destroyed
    gc.collect()
    return path


def write_software_recording(
    path: str | os.PathLike,
    frames: Iterable[tuple[np.ndarray, np.ndarray, float]],
    intrinsics: IntrinsicsModel,
    depth_scale_m: float,
    fps: int = 30,
) -> Path:
    """Record (colour RGB uint8, depth uint16, timestamp ms) triples: one camera, both streams."""
    triples = list(frames)
    spec_c = StreamSpec(intrinsics, "rgb8", fps)
    spec_d = StreamSpec(intrinsics, "z16", fps)
    return write_stream_recording(
        path,
        [(c, t) for c, _, t in triples],
        [(d, t) for _, d, t in triples],
        spec_c,
        spec_d,
        depth_scale_m,
    )
