"""ROS bags for tests, written with rosbags' own writers (rosbag2 MCAP and sqlite3, ROS 1).

The topics are those realsense-ros and ros2_socketcan publish. Pixels and calibration come
from the caller (the tests use the real D435 recording read through pyrealsense2), CAN
frames from real logs read with python-can.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from kerchief.sources.ros_messages import ros_typestore

LAYOUTS = ("mcap", "sqlite3", "ros1")
NS = "/camera/camera"


@dataclass
class BagContent:
    color: list[tuple[np.ndarray, int]]  # (RGB uint8, header stamp ns)
    depth: list[tuple[np.ndarray, int]]  # (uint16 mm, header stamp ns)
    color_k: tuple  # width, height, fx, fy, cx, cy
    depth_k: tuple
    rotation_column_major: tuple = (1, 0, 0, 0, 1, 0, 0, 0, 1)
    translation_m: tuple = (0.0, 0.0, 0.0)
    can: list = field(default_factory=list)  # python-can Messages
    latency_ns: int = 3_000_000  # bag receive time - header stamp
    compressed: bool = False  # colour as png CompressedImage, depth as compressedDepth png
    depth_topic: str = f"{NS}/depth/image_rect_raw"
    color_encoding: str = "rgb8"
    empty_topic: str | None = None  # an Image topic with a connection and no message
    second_depth_topic: str | None = None  # the depth frames once more, raw, on this topic
    second_depth_info: bool = True  # with a camera_info beside it


def _writer(path: Path, layout: str):
    if layout == "ros1":
        from rosbags.rosbag1 import Writer

        return Writer(path)
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if layout == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=9, storage_plugin=plugin)


def write_bag(path: Path, layout: str, content: BagContent) -> Path:
    """``path`` (a folder for rosbag2, a .bag for ROS 1) holding ``content``."""
    ros1 = layout == "ros1"
    ts = ros_typestore(ros1=ros1)
    T = ts.types
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def header(stamp_ns: int, frame: str):
        t = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        kw = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=t, frame_id=frame, **kw)

    def info(k, stamp, frame):
        w, h, fx, fy, cx, cy = k
        kk = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
        arrays = (np.zeros(5), kk, np.eye(3).reshape(-1), np.zeros(12))
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(stamp, frame), height=h, width=w, distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **dict(zip(names, arrays, strict=True)),
        )  # fmt: skip

    def image(px: np.ndarray, enc: str, stamp, frame):
        h, w = px.shape[:2]
        data = np.ascontiguousarray(px).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](
            header=header(stamp, frame), height=h, width=w, encoding=enc, is_bigendian=0,
            step=data.size // h, data=data,
        )  # fmt: skip

    def compressed(px: np.ndarray, depth: bool, stamp, frame):
        if depth:
            ok, buf = cv2.imencode(".png", px)
            data = np.frombuffer(
                b"\0" * 12 + buf.tobytes(), np.uint8
            )  # ConfigHeader, unused for 16UC1
            fmt = "16UC1; compressedDepth png"
        else:
            ok, buf = cv2.imencode(".png", cv2.cvtColor(px, cv2.COLOR_RGB2BGR))
            data, fmt = buf.reshape(-1), "rgb8; png compressed bgr8"
        assert ok
        return T["sensor_msgs/msg/CompressedImage"](
            header=header(stamp, frame), format=fmt, data=data
        )

    events = []  # (receive ns, topic, msgtype, message)
    img_type = "sensor_msgs/msg/CompressedImage" if content.compressed else "sensor_msgs/msg/Image"
    color_topic = f"{NS}/color/image_raw" + ("/compressed" if content.compressed else "")
    depth_topic = content.depth_topic + ("/compressedDepth" if content.compressed else "")
    depth_frame = "camera_depth_optical_frame"
    for px, stamp in content.color:
        msg = (
            compressed(px, False, stamp, "camera_color_optical_frame")
            if content.compressed
            else image(px, content.color_encoding, stamp, "camera_color_optical_frame")
        )
        events.append((stamp + content.latency_ns, color_topic, img_type, msg))
    for px, stamp in content.depth:
        msg = (
            compressed(px, True, stamp, depth_frame)
            if content.compressed
            else image(px, "16UC1", stamp, depth_frame)
        )
        events.append((stamp + content.latency_ns, depth_topic, img_type, msg))
    if content.second_depth_topic:
        for px, stamp in content.depth:
            msg = image(px, "16UC1", stamp, depth_frame)
            events.append(
                (
                    stamp + content.latency_ns,
                    content.second_depth_topic,
                    "sensor_msgs/msg/Image",
                    msg,
                )
            )
    t0 = min(e[0] for e in events)
    if (
        content.second_depth_topic and content.second_depth_info
    ):  # realsense-ros: aligned depth has the colour camera_info
        info_2 = content.second_depth_topic.rsplit("/", 1)[0] + "/camera_info"
        events.append(
            (t0, info_2, "sensor_msgs/msg/CameraInfo", info(content.color_k, t0, depth_frame))
        )
    events.append(
        (
            t0,
            f"{NS}/color/camera_info",
            "sensor_msgs/msg/CameraInfo",
            info(content.color_k, t0, "camera_color_optical_frame"),
        )
    )
    info_topic = depth_topic.rsplit("/", 2 if content.compressed else 1)[0] + "/camera_info"
    events.append(
        (t0, info_topic, "sensor_msgs/msg/CameraInfo", info(content.depth_k, t0, depth_frame))
    )
    ext = T["realsense2_camera_msgs/msg/Extrinsics"](
        rotation=np.asarray(content.rotation_column_major, dtype=np.float64),
        translation=np.asarray(content.translation_m, dtype=np.float64),
    )
    events.append(
        (t0, f"{NS}/extrinsics/depth_to_color", "realsense2_camera_msgs/msg/Extrinsics", ext)
    )
    for m in content.can:
        t = int(round(m.timestamp * 1e9))
        if m.is_fd:
            msg = T["ros2_socketcan_msgs/msg/FdFrame"](
                header=header(t, "can0"), id=m.arbitration_id, is_extended=m.is_extended_id,
                is_error=m.is_error_frame, len=len(m.data), data=np.frombuffer(bytes(m.data), np.uint8),
            )  # fmt: skip
            events.append((t, "/from_can_bus_fd", "ros2_socketcan_msgs/msg/FdFrame", msg))
        else:
            data = np.zeros(8, np.uint8)
            data[: len(m.data)] = np.frombuffer(bytes(m.data), np.uint8)
            msg = T["can_msgs/msg/Frame"](
                header=header(t, "can0"), id=m.arbitration_id, is_rtr=m.is_remote_frame,
                is_extended=m.is_extended_id, is_error=m.is_error_frame, dlc=m.dlc, data=data,
            )  # fmt: skip
            events.append((t, "/from_can_bus", "can_msgs/msg/Frame", msg))
    events.sort(key=lambda e: e[0])
    with _writer(path, layout) as w:
        conns = {}
        if content.empty_topic:
            w.add_connection(content.empty_topic, "sensor_msgs/msg/Image", typestore=ts)
        for t, topic, msgtype, msg in events:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], t, ser(msg, msgtype))
    return path
