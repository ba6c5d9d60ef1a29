"""Write a RealSense recording without a camera, through pyrealsense2's software device.

Used to make test recordings and to turn other RGB-D data into files any RealSense tool
plays. pyrealsense2 2.58+ records ROS 2 ``.db3`` files only.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from kerchief.capture.manifest import IntrinsicsModel
from kerchief.capture.sources.realsense import import_pyrealsense2
from kerchief.errors import ConfigError


def _rs_intrinsics(rs, k: IntrinsicsModel):
    i = rs.intrinsics()
    i.width, i.height = k.width, k.height
    i.fx, i.fy, i.ppx, i.ppy = k.fx, k.fy, k.cx, k.cy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def write_software_recording(
    path: str | os.PathLike,
    frames: Iterable[tuple[np.ndarray, np.ndarray, float]],
    intrinsics: IntrinsicsModel,
    depth_scale_m: float,
    fps: int = 30,
) -> Path:
    """Record (color RGB uint8, depth uint16, hardware timestamp ms) triples to ``path``."""
    rs = import_pyrealsense2()
    path = Path(path)
    if path.suffix != ".db3":
        raise ConfigError(f"{path}: pyrealsense2 records .db3 files only")
    w, h = intrinsics.width, intrinsics.height
    dev = rs.software_device()
    depth_sensor, color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    streams = []
    for uid, (kind, fmt, bpp) in enumerate(
        [(rs.stream.depth, rs.format.z16, 2), (rs.stream.color, rs.format.rgb8, 3)]
    ):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = w, h, fps, bpp, fmt
        vs.intrinsics = _rs_intrinsics(rs, intrinsics)
        streams.append(vs)
    depth_profile = depth_sensor.add_video_stream(streams[0])
    color_profile = color_sensor.add_video_stream(streams[1])
    depth_sensor.add_read_only_option(rs.option.depth_units, float(depth_scale_m))
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    identity.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(color_profile, identity)
    dev.create_matcher(rs.matchers.dlr_c)
    recorder = rs.recorder(str(path), dev)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    queue = rs.frame_queue(16)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    for n, (color, depth, t_ms) in enumerate(frames):
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, np.ascontiguousarray(depth, np.uint16), 2),
            (color_sensor, color_profile, np.ascontiguousarray(color, np.uint8), 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pixels, bpp, bpp * w
            f.timestamp, f.frame_number = float(t_ms), n
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
        while queue.poll_for_frame():  # keep the queue from filling up
            pass
    for s in (depth_sensor, color_sensor):
        s.stop()
        s.close()
    del recorder  # the file is finalised when the recorder is destroyed
    gc.collect()
    return path
