"""ROS bags as a frame source: rosbag2 (MCAP or sqlite3) folders and ROS 1 ``.bag`` files.

Read with ``rosbags`` (pure Python, no ROS install), streaming: messages come in bag order and
only the pairer's few frames are held. Topics are found by message type
(``sensor_msgs/Image``, ``sensor_msgs/CompressedImage``; encodings in
:mod:`kerchief.sources.ros_messages`); where several colour or depth topics match,
``color_topic``/``depth_topic`` choose. Each image topic's intrinsics and distortion come
from the ``camera_info`` nearest to it in the topic tree (``/camera/color/image_raw`` ->
``/camera/color/camera_info``). Depth-to-colour extrinsics, in order: realsense-ros's
``.../extrinsics/depth_to_color``, ``/tf_static`` from the depth image's ``frame_id`` to the
colour one's, the RealSense SDK's per-stream ``.../tf/0``. A depth topic named
``aligned_depth_to_color`` is already registered (``depth_registered``).

Time: ``header.stamp`` is the device time (colour and depth are paired on it, as
:mod:`kerchief.sources.pairing` does for every source), the bag's receive time of the depth
message the host time; the session's clock fit relates the two. CAN frames
(``can_msgs/msg/Frame``, FD frames) are read in a second pass by :func:`iter_can`.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from kerchief.capture.manifest import CameraModel, ExtrinsicsModel
from kerchief.capture.problems import Problems
from kerchief.errors import ConfigError, DataError, MissingDependencyError
from kerchief.sources import ros_messages as rm
from kerchief.sources.base import FrameSource
from kerchief.sources.pairing import COLOR, DEPTH, StreamPairer, pair_tolerance_ms
from kerchief.types import Frame

PEEK_MESSAGES = 16  # first messages of a stream read to tell its encoding and frame rate
REALSENSE_DEPTH_UNITS = "option/Depth Units/value"  # the RealSense SDK's depth-units topic


def open_bag(path: str | os.PathLike):
    """An open ``rosbags`` AnyReader; a missing, damaged or non-bag path is a DataError."""
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise MissingDependencyError("rosbags", "ros", "ROS bags") from None
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: ROS bag not found")
    if path.is_file() and path.suffix != ".bag":
        if not (path.parent / "metadata.yaml").exists():
            raise DataError(
                f"{path}: not a ROS 1 .bag; a rosbag2 recording is the folder holding "
                "metadata.yaml and its .mcap/.db3 files"
            )
        path = path.parent
    is_ros1 = path.suffix == ".bag"
    try:
        reader = AnyReader([path], default_typestore=rm.ros_typestore(ros1=is_ros1))
        reader.open()
    except Exception as err:  # rosbags raises its own errors and plain ones on damage
        raise DataError(
            f"{path}: unreadable ROS bag ({type(err).__name__}: {err}); a recording cut short "
            "needs its index rebuilt first (rosbag reindex, ros2 bag reindex, mcap recover)"
        ) from None
    return reader


def _peek(reader, conn, n: int = PEEK_MESSAGES) -> list:
    """The first ``n`` deserialisable messages of one connection (fewer if it has fewer);
    a damaged one is left for the stream to count."""
    try:
        raw = list(itertools.islice(reader.messages(connections=[conn]), n))
    except Exception as err:
        raise DataError(f"{conn.topic}: unreadable ({type(err).__name__}: {err})") from None
    out = []
    for _, _, data in raw:
        try:
            out.append(reader.deserialize(data, conn.msgtype))
        except Exception:  # noqa: S112 - counted when the stream reaches it
            continue
    return out


def _common_depth(a: str, b: str) -> int:
    pa, pb = a.strip("/").split("/"), b.strip("/").split("/")
    return sum(1 for _ in itertools.takewhile(lambda p: p[0] == p[1], zip(pa, pb, strict=False)))


def _nearest(topic: str, conns: list):
    """The connection whose topic shares the longest prefix with ``topic`` (None if none);
    two equally near are refused: which camera the intrinsics belong to would be a guess."""
    scored = sorted(conns, key=lambda c: -_common_depth(topic, c.topic))
    if not scored or _common_depth(topic, scored[0].topic) == 0:
        return None
    best = _common_depth(topic, scored[0].topic)
    tied = [c.topic for c in scored if _common_depth(topic, c.topic) == best]
    if len(set(tied)) > 1:
        raise DataError(f"{topic}: camera_info topics {', '.join(tied)} are equally near; "
                        "record the camera_info beside the image topic")  # fmt: skip
    return scored[0]


def _fps(stamps_ns: list[int]) -> float | None:
    gaps = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    gaps = gaps[gaps > 0]
    return None if gaps.size == 0 else 1e9 / float(np.median(gaps))


class RosbagSource(FrameSource):
    """Colour/depth pairs of a ROS bag. ``max_pair_gap_ms``: pairing tolerance (default half
    the slower stream's period)."""

    def __init__(
        self,
        path: str | os.PathLike,
        color_topic: str | None = None,
        depth_topic: str | None = None,
        max_pair_gap_ms: float | None = None,
    ) -> None:
        super().__init__()
        self.path = Path(path)
        if max_pair_gap_ms is not None:
            pair_tolerance_ms(1.0, 1.0, max_pair_gap_ms)
        self.color_topic, self.depth_topic = color_topic, depth_topic
        self.max_pair_gap_ms = max_pair_gap_ms
        self.problems = Problems()
        self.distortion: dict[str, dict] = {}  # colour/depth -> camera_info topic, model, coeffs
        self.chosen_topics: dict[str, str] = {}  # color_topic/depth_topic -> the topic read
        self._camera: CameraModel | None = None
        self._index = 0

    # --- choosing topics and reading the calibration -------------------------------------

    def _choose(self, kind: str, wanted: str | None, flag: str) -> tuple:
        """(connection, its first messages) of the colour or depth stream."""
        images = [c for c in self._reader.connections if c.msgtype in (rm.IMAGE, rm.COMPRESSED)]
        if wanted is not None:
            conn = next((c for c in images if c.topic == wanted), None)
            if conn is None:
                listed = ", ".join(sorted({c.topic for c in images})) or "none"
                raise ConfigError(
                    f"{flag} {wanted}: no image topic of that name (image topics: {listed})"
                )
            first = _peek(self._reader, conn)
            if not first:
                why = "has no messages" if not conn.msgcount else "has no readable message"
                raise DataError(f"{self.path}: topic {wanted} {why}")
            got, enc = rm.image_kind(conn.msgtype, first[0])
            if got != kind:
                raise DataError(f"{wanted}: encoding {enc!r} is not a supported {kind} encoding")
            return conn, first
        found, seen = [], []
        for conn in images:
            first = _peek(self._reader, conn) if conn.msgcount else []
            got, enc = rm.image_kind(conn.msgtype, first[0]) if first else (None, "no messages")
            seen.append(f"{conn.topic} ({enc})")
            if got == kind:
                found.append((conn, first))
        if not found:
            raise DataError(
                f"{self.path}: no {kind} image topic with messages (image topics: "
                f"{', '.join(seen) or 'none'})"
            )
        if len(found) > 1:
            names = ", ".join(c.topic for c, _ in found)
            raise ConfigError(
                f"{self.path}: several {kind} topics ({names}); choose one with {flag}"
            )
        return found[0]

    def _intrinsics(self, topic: str, kind: str):
        infos = [c for c in self._reader.connections if c.msgtype == rm.CAMERA_INFO and c.msgcount]
        conn = _nearest(topic, infos)
        if conn is None:
            raise DataError(f"{self.path}: no camera_info for {topic}; its intrinsics are needed")
        try:
            k, dist = rm.intrinsics_from(_peek(self._reader, conn, 1)[0])
        except (rm.BadMessage, ValueError) as err:
            raise DataError(f"{conn.topic}: {err}") from None
        self.distortion[kind] = {"topic": conn.topic, **dist}
        return k

    def _extrinsics(self, color_frame: str, depth_frame: str) -> ExtrinsicsModel:
        conns = self._reader.connections
        for c in conns:
            if c.msgtype == rm.RS_EXTRINSICS and "depth_to_color" in c.topic and c.msgcount:
                return rm.rs_extrinsics(_peek(self._reader, c, 1)[0])
        tree = rm.TransformTree()
        for c in conns:
            if c.msgtype == rm.TF and c.topic.rstrip("/").endswith("tf_static"):
                for msg in _peek(self._reader, c, c.msgcount):
                    tree.add(msg)
        m = tree.between(depth_frame, color_frame) if tree.parent else None
        if m is not None:
            return rm.extrinsics_model(m)
        m = self._sdk_extrinsics(conns)
        if m is not None:
            return rm.extrinsics_model(m)
        self.problems.add(
            "no_extrinsics",
            f"{self.path}: no depth-to-colour extrinsics (realsense extrinsics topic, "
            f"/tf_static from {depth_frame or '?'} to {color_frame or '?'}); identity assumed",
        )
        return ExtrinsicsModel()

    def _sdk_extrinsics(self, conns) -> np.ndarray | None:
        """RealSense SDK recordings: ``<stream>/tf/0`` maps the reference stream into each."""

        def stream_tf(image_topic: str):
            base = image_topic.rsplit("/image/", 1)[0]
            return next(
                (c for c in conns if c.msgtype == rm.TRANSFORM and c.topic == f"{base}/tf/0"), None
            )

        tc, td = stream_tf(self._color_conn.topic), stream_tf(self._depth_conn.topic)
        if tc is None or td is None:
            return None
        c = rm.transform_matrix(_peek(self._reader, tc, 1)[0])
        d = rm.transform_matrix(_peek(self._reader, td, 1)[0])
        return c @ np.linalg.inv(d)

    def _depth_scale_m(self, depth_msgtype: str, enc: str) -> float:
        """REP 118: 16-bit depth in millimetres, unless the RealSense SDK records its units."""
        if depth_msgtype == rm.IMAGE and enc.lower() in ("16uc1", "mono16"):
            base = self._depth_conn.topic.split("/sensor_")[0]
            for c in self._reader.connections:
                if c.msgtype == rm.FLOAT32 and c.topic.startswith(base) and c.topic.endswith(
                    REALSENSE_DEPTH_UNITS
                ) and c.msgcount:  # fmt: skip
                    value = float(_peek(self._reader, c, 1)[0].data)
                    if 1e-9 < value <= 1.0:
                        return value
        return 0.001

    # --- FrameSource ---------------------------------------------------------------------

    def _open(self) -> None:
        self._reader = open_bag(self.path)
        try:
            self._open_streams()
        except BaseException:
            self._reader.close()
            raise

    def _open_streams(self) -> None:
        self._color_conn, color_first = self._choose("color", self.color_topic, "--color-topic")
        self._depth_conn, depth_first = self._choose("depth", self.depth_topic, "--depth-topic")
        self.chosen_topics = {
            "color_topic": self._color_conn.topic,
            "depth_topic": self._depth_conn.topic,
        }
        color_k = self._intrinsics(self._color_conn.topic, "color")
        depth_k = self._intrinsics(self._depth_conn.topic, "depth")
        c_frame, d_frame = (str(m[0].header.frame_id) for m in (color_first, depth_first))
        # frame ids alone do not tell (the RealSense SDK names both streams "0")
        registered = "aligned_depth_to_color" in self._depth_conn.topic
        ext = ExtrinsicsModel() if registered else self._extrinsics(c_frame, d_frame)
        self._depth_enc = rm.image_kind(self._depth_conn.msgtype, depth_first[0])[1]
        self._depth_scale = self._depth_scale_m(self._depth_conn.msgtype, self._depth_enc)
        fps_c = _fps([rm.stamp_ns(m) for m in color_first])
        fps_d = _fps([rm.stamp_ns(m) for m in depth_first])
        if fps_c is None and fps_d is None:
            raise DataError(f"{self.path}: one frame per stream; no frame rate can be told")
        fps_c, fps_d = fps_c or fps_d, fps_d or fps_c
        tolerance = pair_tolerance_ms(fps_c, fps_d, self.max_pair_gap_ms)
        self._camera = CameraModel(
            model="ROS bag", fps=min(fps_c, fps_d), color=color_k, depth=depth_k,
            depth_scale_m=self._depth_scale, depth_to_color=ext, depth_registered=registered,
        )  # fmt: skip
        self._pairer = StreamPairer(tolerance, fps_c, fps_d, self.problems, source=str(self.path))
        self._messages = self._reader.messages(connections=[self._color_conn, self._depth_conn])
        self._ended = False
        self._first = self._next_pair()
        if self._first is None:
            raise DataError(self._pairer.no_pair_message())

    def camera(self) -> CameraModel:
        self._require_open()
        return self._camera

    def _push(self, conn, t_ns: int, raw: bytes) -> None:
        stream = COLOR if conn is self._color_conn else DEPTH
        k = self._camera.color if stream == COLOR else self._camera.depth
        number = self._pairer.counts[stream]
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
            px = (
                rm.decode_color(conn.msgtype, msg)
                if stream == COLOR
                else rm.decode_depth(conn.msgtype, msg, self._depth_scale)
            )
        except Exception as err:  # BadMessage, or the deserialiser's own errors
            self.problems.add("corrupt_frame", f"{conn.topic} message {number}: {err}; skipped")
            return
        if px.shape[:2] != (k.height, k.width):
            self.problems.add(
                "frame_size",
                f"{conn.topic} message {number}: {px.shape[1]}x{px.shape[0]}, camera_info says "
                f"{k.width}x{k.height}; skipped",
            )
            return
        self._pairer.push(stream, rm.stamp_ns(msg) / 1e6, number, (px, t_ns, rm.stamp_ns(msg)))

    def _next_pair(self) -> Frame | None:
        while True:
            pair = self._pairer.pop()
            if pair is not None:
                (color, _, _), (depth, host_ns, device_ns) = pair[0], pair[1]
                frame = Frame(self._index, host_ns, color, depth, device_t_ns=device_ns)
                self._index += 1
                return frame
            if self._ended:
                return None
            try:
                conn, t_ns, raw = next(self._messages)
            except StopIteration:
                self._end()
                continue
            except Exception as err:  # a damaged chunk or a file cut short
                self.problems.add(
                    "bag_truncated",
                    f"{self.path}: unreadable after {sum(self._pairer.counts.values())} "
                    f"image messages ({type(err).__name__}: {err}); the rest is skipped",
                )
                self._end()
                continue
            self._push(conn, int(t_ns), raw)

    def _end(self) -> None:
        self._pairer.end()
        self._ended = True

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        if self._first is not None:
            first, self._first = self._first, None
            return first
        return self._next_pair()

    def _close(self) -> None:
        self._messages.close()
        self._reader.close()


def iter_can(path: str | os.PathLike, problems: Problems) -> Iterator:
    """python-can Messages of every CAN topic of the bag, in bag order, stamped with the
    bag's receive time (the host clock, as the frames' host time). Damage ends or skips,
    counted in ``problems``."""
    reader = open_bag(path)
    try:
        conns = [
            c for c in reader.connections
            if c.msgtype == rm.CAN_FRAME or c.msgtype in rm.CAN_FD_FRAMES
        ]  # fmt: skip
        if not conns:
            return
        messages = reader.messages(connections=conns)
        n = 0
        while True:
            try:
                conn, t_ns, raw = next(messages)
            except StopIteration:
                break
            except Exception as err:
                problems.add("bag_truncated", f"{path}: CAN unreadable after {n} messages ({err})")
                break
            n += 1
            try:
                yield rm.can_message(
                    conn.msgtype, reader.deserialize(raw, conn.msgtype), t_ns / 1e9
                )
            except Exception as err:  # BadMessage, or the deserialiser's own errors
                problems.add("corrupt_can_frame", f"{conn.topic} message {n}: {err}; skipped")
    finally:
        reader.close()
