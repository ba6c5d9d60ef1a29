"""ROS message contents as kerchief needs them: image pixels, camera intrinsics, transforms, CAN.

The helpers of :mod:`kerchief.sources.rosbag`, kept apart from the bag walking. Messages are
the objects ``rosbags`` deserialises (ROS 1 and ROS 2 alike). A message that cannot be used
raises :class:`BadMessage` with the reason; the source counts and names it.

Encodings (REP 118 for depth): colour ``rgb8 bgr8 rgba8 bgra8 mono8 yuv422 (UYVY)
yuv422_yuy2`` and ``CompressedImage`` jpeg/png; depth ``16UC1``/``mono16`` (device units,
millimetres unless the bag says otherwise), ``32FC1`` (metres, stored as millimetres) and
``compressedDepth`` png of either.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from kerchief.capture.manifest import ExtrinsicsModel, IntrinsicsModel

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
TRANSFORM = "geometry_msgs/msg/Transform"
RS_EXTRINSICS = "realsense2_camera_msgs/msg/Extrinsics"
FLOAT32 = "std_msgs/msg/Float32"
CAN_FRAME = "can_msgs/msg/Frame"
CAN_FD_FRAMES = ("can_msgs/msg/FrameFd", "ros2_socketcan_msgs/msg/FdFrame")

# ROS image encoding -> kerchief colour format (sources.color_formats)
COLOR_ENCODINGS = {
    "rgb8": "rgb8", "bgr8": "bgr8", "rgba8": "rgba8", "bgra8": "bgra8", "mono8": "y8",
    "yuv422": "uyvy", "uyvy": "uyvy", "yuv422_yuy2": "yuyv", "yuyv": "yuyv",
}  # fmt: skip
DEPTH_ENCODINGS = {"16uc1": 2, "mono16": 2, "32fc1": 4}
# Definitions of the message types realsense-ros and ros2_socketcan publish, for bags that
# carry none (rosbag2 sqlite3 before Iron); a bag's own definitions take precedence.
EXTRA_MSG_DEFS = {
    CAN_FRAME: "std_msgs/Header header\nuint32 id\nbool is_rtr\nbool is_extended\n"
    "bool is_error\nuint8 dlc\nuint8[8] data\n",
    "ros2_socketcan_msgs/msg/FdFrame": "std_msgs/Header header\nuint32 id\nbool is_extended\n"
    "bool is_error\nuint8 len\nuint8[] data\n",
    RS_EXTRINSICS: "float64[9] rotation\nfloat64[3] translation\n",
}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_MAX_DEPTH_UNITS = 65535


class BadMessage(ValueError):
    """A message kerchief cannot use; the text says why."""


def ros_typestore(ros1: bool = False):
    """A rosbags typestore with the standard messages plus :data:`EXTRA_MSG_DEFS`."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in EXTRA_MSG_DEFS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def stamp_ns(msg) -> int:
    """``header.stamp`` in integer nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def image_kind(msgtype: str, msg) -> tuple[str | None, str]:
    """("color" | "depth" | None, the encoding as the message names it)."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format)
        if "compresseddepth" in fmt.lower():
            return "depth", fmt
        known = any(k in fmt.lower() for k in ("jpeg", "jpg", "png"))
        return ("color" if known else None), fmt
    enc = str(msg.encoding)
    if enc.lower() in DEPTH_ENCODINGS:
        return "depth", enc
    return ("color" if enc in COLOR_ENCODINGS else None), enc


def _rows(msg, bpp: int) -> np.ndarray:
    """The (height, width*bpp) pixel bytes of an Image, row padding dropped."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if step < w * bpp or data.size < step * h or h == 0 or w == 0:
        raise BadMessage(
            f"{data.size} bytes with step {step}, a {w}x{h} {msg.encoding} image needs "
            f"{w * h * bpp}"
        )
    return data[: step * h].reshape(h, step)[:, : w * bpp]


def decode_color(msgtype: str, msg) -> np.ndarray:
    """RGB uint8 (height, width, 3)."""
    from kerchief.sources.color_formats import BYTES_PER_PIXEL, to_rgb

    if msgtype == COMPRESSED:
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise BadMessage(f"{msg.format} data does not decode")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    fmt = COLOR_ENCODINGS.get(str(msg.encoding))
    if fmt is None:
        raise BadMessage(f"colour encoding {msg.encoding!r} is not supported")
    return to_rgb(_rows(msg, BYTES_PER_PIXEL[fmt]), fmt, int(msg.width), int(msg.height))


def metres_to_units(depth_m: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Float metres -> uint16 units of ``depth_scale_m``; NaN, inf, <= 0 and beyond range: 0."""
    units = np.rint(np.asarray(depth_m, dtype=np.float64) / depth_scale_m)
    bad = ~np.isfinite(units) | (units <= 0) | (units > _MAX_DEPTH_UNITS)
    units[bad] = 0
    return units.astype(np.uint16)


def decode_depth(msgtype: str, msg, depth_scale_m: float) -> np.ndarray:
    """uint16 (height, width) in units of ``depth_scale_m``."""
    if msgtype == COMPRESSED:
        return _decode_compressed_depth(msg, depth_scale_m)
    enc = str(msg.encoding).lower()
    if enc not in DEPTH_ENCODINGS:
        raise BadMessage(f"depth encoding {msg.encoding!r} is not supported")
    rows = np.ascontiguousarray(_rows(msg, DEPTH_ENCODINGS[enc]))
    h, w = int(msg.height), int(msg.width)
    order = ">" if msg.is_bigendian else "<"
    if enc == "32fc1":
        return metres_to_units(rows.view(f"{order}f4").reshape(h, w), depth_scale_m)
    return rows.view(f"{order}u2").reshape(h, w).astype(np.uint16)


def _decode_compressed_depth(msg, depth_scale_m: float) -> np.ndarray:
    """compressed_depth_image_transport: a 12-byte header (format, quantisation A, B), then
    a PNG of uint16 depth (16UC1) or of quantised inverse depth (32FC1: z = A / (q - B))."""
    fmt = str(msg.format).lower()
    raw = bytes(np.asarray(msg.data, dtype=np.uint8))
    start = raw.find(_PNG_MAGIC)
    if "png" not in fmt or start < 0:
        raise BadMessage(f"compressedDepth format {msg.format!r}: only png is supported")
    img = cv2.imdecode(np.frombuffer(raw[start:], np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise BadMessage(f"{msg.format} data is not a 16-bit single-channel PNG")
    if fmt.startswith("16uc1") or fmt.startswith("mono16"):
        return img
    if not fmt.startswith("32fc1") or start < 12:
        raise BadMessage(f"compressedDepth format {msg.format!r} is not supported")
    _, quant_a, quant_b = struct.unpack_from("<iff", raw, 0)
    q = img.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth_m = np.where(img > 0, quant_a / (q - quant_b), np.nan)
    return metres_to_units(depth_m, depth_scale_m)


def intrinsics_from(info) -> tuple[IntrinsicsModel, dict]:
    """(pinhole intrinsics, {"model", "coeffs"}) of a CameraInfo (ROS 1 ``K``/``D`` or ROS 2
    ``k``/``d``)."""
    k = np.asarray(getattr(info, "k", None) if hasattr(info, "k") else info.K, dtype=float)
    d = getattr(info, "d", None) if hasattr(info, "d") else info.D
    if k.size != 9 or not (k[0] > 0 and k[4] > 0):
        raise BadMessage("camera_info holds no intrinsics (K is zero)")
    model = IntrinsicsModel(
        width=int(info.width), height=int(info.height),
        fx=float(k[0]), fy=float(k[4]), cx=float(k[2]), cy=float(k[5]),
    )  # fmt: skip
    coeffs = [float(v) for v in np.asarray(d, dtype=float).reshape(-1)]
    return model, {"model": str(info.distortion_model), "coeffs": coeffs}


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = x * x + y * y + z * z + w * w
    if not n > 0:
        raise BadMessage("a transform's rotation quaternion is zero")
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])  # fmt: skip


def transform_matrix(t) -> np.ndarray:
    """4x4 of a geometry_msgs/Transform: child (or stream) coordinates -> parent."""
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(t.rotation)
    m[:3, 3] = [float(t.translation.x), float(t.translation.y), float(t.translation.z)]
    return m


def extrinsics_model(m: np.ndarray) -> ExtrinsicsModel:
    return ExtrinsicsModel(rotation=m[:3, :3].tolist(), translation_m=m[:3, 3].tolist())


def rs_extrinsics(msg) -> ExtrinsicsModel:
    """realsense2_camera_msgs/Extrinsics: librealsense's column-major rotation."""
    rot = np.asarray(msg.rotation, dtype=float).reshape(3, 3).T
    return ExtrinsicsModel(rotation=rot.tolist(), translation_m=[float(v) for v in msg.translation])


class TransformTree:
    """/tf_static transforms; :meth:`between` composes a chain through common ancestors."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, tf_message) -> None:
        for ts in tf_message.transforms:
            child = str(ts.child_frame_id).lstrip("/")
            self.parent[child] = (
                str(ts.header.frame_id).lstrip("/"),
                transform_matrix(ts.transform),
            )

    def _to_root(self, frame: str) -> tuple[str, np.ndarray]:
        m, seen = np.eye(4), {frame}
        while frame in self.parent:
            frame, step = self.parent[frame][0], self.parent[frame][1]
            m = step @ m
            if frame in seen:
                raise BadMessage("/tf_static has a loop")
            seen.add(frame)
        return frame, m

    def between(self, source: str, target: str) -> np.ndarray | None:
        """4x4 mapping ``source`` coordinates into ``target``'s, None if not connected."""
        if not source or not target:
            return None
        root_s, s = self._to_root(source.lstrip("/"))
        root_t, t = self._to_root(target.lstrip("/"))
        if root_s != root_t:
            return None
        return np.linalg.inv(t) @ s


def can_message(msgtype: str, msg, t_s: float):
    """A python-can Message from can_msgs/Frame or an FD frame; ``t_s`` its timestamp."""
    import can

    fd = msgtype in CAN_FD_FRAMES
    n = int(getattr(msg, "len", getattr(msg, "dlc", 0)))
    data = bytes(np.asarray(msg.data, dtype=np.uint8).reshape(-1))
    limit = 64 if fd else 8
    if n > limit or n > len(data):
        raise BadMessage(f"CAN frame id 0x{int(msg.id):x} says {n} data bytes, carries {len(data)}")
    is_rtr = bool(getattr(msg, "is_rtr", False))
    return can.Message(
        timestamp=t_s, arbitration_id=int(msg.id), is_extended_id=bool(msg.is_extended),
        is_remote_frame=is_rtr, is_error_frame=bool(msg.is_error), is_fd=fd,
        dlc=n, data=b"" if is_rtr else data[:n],
    )  # fmt: skip
