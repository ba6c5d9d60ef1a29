"""LeRobot dataset format v3.0: paths, feature declarations, info.json and table schemas.

Everything here is the on-disk contract that ``lerobot.datasets.LeRobotDataset`` (0.7.x)
reads; tests/lerobot_compat/check_dataset.py verifies it against the real library.
Written from the format (meta/info.json, meta/stats.json, meta/tasks.parquet,
meta/episodes/chunk-XXX/file-XXX.parquet, data/..., videos/<key>/...), not from its code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pyarrow as pa

from kerchief.datasets.stats import STAT_KEYS

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"

COLOR_KEY = "observation.images.color"
DEPTH_KEY = "observation.images.depth"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
UNFOLDING_KEY = "observation.unfolding_ratio"
AREA_KEY = "observation.area_m2"
# Not under "observation.": policies take observation.* as inputs; these are bookkeeping.
CAPTURE_TIME_KEY = "capture_t_ns"  # host clock of the frame, integer ns
SESSION_FRAME_KEY = "session_frame_index"  # the frame's index in its session folder
VALID_KEY = "signal_valid"  # --missing fill: per feature, measured (True) or filled (False)

# metrics.parquet column -> position in the vector feature, in order.
STATE_COLUMNS: tuple[str, ...] = (
    "joint_1_rad",
    "joint_2_rad",
    "motor_pos_1_rev",
    "motor_pos_2_rev",
    "motor_vel_1_rev_s",
    "motor_vel_2_rev_s",
)
ACTION_COLUMNS: tuple[str, ...] = ("motor_cmd_1_rev", "motor_cmd_2_rev")

DEFAULT_FEATURE_NAMES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
DepthMode = Literal["none", "rgb", "image", "video"]
# none: no depth; rgb: an 8-bit 3-channel video that image policies take as another camera;
# image / video: the depth map itself (1 channel, mm), for analysis and 1-channel models.
DEPTH_MODES: tuple[str, ...] = ("none", "rgb", "image", "video")


@dataclass(frozen=True)
class VideoCodec:
    """How a video feature is encoded; recorded in info.json the way LeRobot records it."""

    encoder: str  # PyAV encoder name
    codec: str  # stream codec name as a decoder reports it
    pix_fmt: str
    gop: int
    crf: int | None
    preset: int | str | None
    extra_options: dict[str, str]

    def options(self) -> dict[str, str]:
        opts = {"g": str(self.gop)}
        if self.crf is not None:
            opts["crf"] = str(self.crf)
        if self.preset is not None:
            opts["preset"] = str(self.preset)
        opts.update(self.extra_options)
        return opts


# LeRobot's own RGB default: SVT-AV1, yuv420p, keyframe every 2 frames (fast random access).
COLOR_CODECS: dict[str, VideoCodec] = {
    "av1": VideoCodec("libsvtav1", "av1", "yuv420p", 2, 30, 12, {}),
    "h264": VideoCodec("libx264", "h264", "yuv420p", 2, 23, "veryfast", {}),
}
# LeRobot's depth default: 12-bit log-quantized depth, HEVC gray12le, lossless x265.
# log-level=error: x265 otherwise prints a dozen info lines per file.
DEPTH_CODEC = VideoCodec(
    "libx265", "hevc", "gray12le", 2, None, None, {"x265-params": "lossless=1:log-level=error"}
)
DEPTH_MIN_M = 0.01
DEPTH_MAX_M = 10.0
DEPTH_SHIFT_M = 3.5
# --depth rgb: gray level 1 at DEPTH_RGB_NEAR_M to 255 at DEPTH_RGB_FAR_M (clipped), 0 invalid
DEPTH_RGB_NEAR_M = 0.1
DEPTH_RGB_FAR_M = 2.0


def scalar(dtype: str) -> dict[str, Any]:
    return {"dtype": dtype, "shape": [1], "names": None}


def build_features(
    height: int,
    width: int,
    fps: int,
    depth: DepthMode,
    color_codec: VideoCodec,
    missing: str = "drop",
) -> dict[str, dict[str, Any]]:
    """The ``features`` block of info.json (kerchief's features, then LeRobot's defaults).

    ``missing`` "fill" adds the :data:`VALID_KEY` feature (see datasets/signals.py)."""
    feats: dict[str, dict[str, Any]] = {
        COLOR_KEY: {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": video_info(color_codec, height, width, fps, channels=3, is_depth=False),
        }
    }
    if depth == "video":
        info = video_info(DEPTH_CODEC, height, width, fps, channels=1, is_depth=True)
        info.update(
            {
                "video.depth_min": DEPTH_MIN_M,
                "video.depth_max": DEPTH_MAX_M,
                "video.shift": DEPTH_SHIFT_M,
                "video.use_log": True,
                "depth_unit": "mm",
            }
        )
        feats[DEPTH_KEY] = {
            "dtype": "video",
            "shape": [height, width, 1],
            "names": ["height", "width", "channels"],
            "info": info,
        }
    elif depth == "rgb":
        info = video_info(color_codec, height, width, fps, channels=3, is_depth=False)
        info.update(
            {
                "depth_encoding": "gray8_linear",
                "depth_near_m": DEPTH_RGB_NEAR_M,
                "depth_far_m": DEPTH_RGB_FAR_M,
            }
        )
        feats[DEPTH_KEY] = {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": info,
        }
    elif depth == "image":
        feats[DEPTH_KEY] = {
            "dtype": "image",
            "shape": [height, width, 1],
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, "depth_unit": "mm"},
        }
    feats[STATE_KEY] = {
        "dtype": "float32",
        "shape": [len(STATE_COLUMNS)],
        "names": list(STATE_COLUMNS),
    }
    feats[ACTION_KEY] = {
        "dtype": "float32",
        "shape": [len(ACTION_COLUMNS)],
        "names": list(ACTION_COLUMNS),
    }
    feats[UNFOLDING_KEY] = scalar("float32")
    feats[AREA_KEY] = scalar("float32")
    if missing == "fill":
        feats[VALID_KEY] = {
            "dtype": "bool",
            "shape": [4],
            "names": [STATE_KEY, ACTION_KEY, UNFOLDING_KEY, AREA_KEY],
        }
    feats[CAPTURE_TIME_KEY] = scalar("int64")
    feats[SESSION_FRAME_KEY] = scalar("int64")
    feats["timestamp"] = scalar("float32")
    for name in DEFAULT_FEATURE_NAMES[1:]:
        feats[name] = scalar("int64")
    return feats


def video_info(
    codec: VideoCodec, height: int, width: int, fps: int, channels: int, is_depth: bool
) -> dict[str, Any]:
    return {
        "video.height": height,
        "video.width": width,
        "video.codec": codec.codec,
        "video.pix_fmt": codec.pix_fmt,
        "video.fps": fps,
        "video.channels": channels,
        "has_audio": False,
        "video.g": codec.gop,
        "video.crf": codec.crf,
        "video.preset": codec.preset,
        "video.fast_decode": 0,
        "video.video_backend": "pyav",
        "video.extra_options": dict(codec.extra_options),
        "is_depth_map": is_depth,
    }


def depth_mode_of(features: dict[str, dict]) -> str:
    """The --depth mode a features block was built with."""
    ft = features.get(DEPTH_KEY)
    if ft is None:
        return "none"
    if ft["dtype"] == "video" and list(ft["shape"])[-1] == 3:
        return "rgb"
    return ft["dtype"]


def missing_mode_of(features: dict[str, dict]) -> str:
    """The --missing rule a features block was built with."""
    return "fill" if VALID_KEY in features else "drop"


def video_keys(features: dict[str, dict]) -> list[str]:
    return [k for k, f in features.items() if f["dtype"] == "video"]


def data_keys(features: dict[str, dict]) -> list[str]:
    """Columns of the data parquet files (everything except videos)."""
    return [k for k, f in features.items() if f["dtype"] != "video"]


def build_info(
    features: dict[str, dict], fps: int, total_episodes: int, total_frames: int, total_tasks: int
) -> dict[str, Any]:
    return {
        "codebase_version": CODEBASE_VERSION,
        "fps": fps,
        "features": features,
        "total_episodes": total_episodes,
        "total_frames": total_frames,
        "total_tasks": total_tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_MB,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if video_keys(features) else None,
        "robot_type": "kerchief_tendon_wrist",
        "splits": {"train": f"0:{total_episodes}"},
    }


def _arrow_type(feature: dict) -> pa.DataType:
    if feature["dtype"] == "image":
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    value = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    shape = list(feature["shape"])
    if shape == [1]:
        return value
    return pa.list_(value, shape[0])


def data_schema(features: dict[str, dict]) -> pa.Schema:
    """Arrow schema of the data files, with the Hugging Face ``datasets`` feature metadata."""
    fields = [pa.field(k, _arrow_type(features[k])) for k in data_keys(features)]
    hf: dict[str, Any] = {}
    for k in data_keys(features):
        f = features[k]
        if f["dtype"] == "image":
            hf[k] = {"_type": "Image"}
        elif list(f["shape"]) == [1]:
            hf[k] = {"dtype": f["dtype"], "_type": "Value"}
        else:
            hf[k] = {
                "feature": {"dtype": f["dtype"], "_type": "Value"},
                "length": int(f["shape"][0]),
                "_type": "List",
            }
    meta = {b"huggingface": json.dumps({"info": {"features": hf}}).encode()}
    return pa.schema(fields, metadata=meta)


def _stat_type(feature: dict, key: str) -> pa.DataType:
    if key == "count":
        return pa.list_(pa.int64())
    if feature["dtype"] in ("video", "image"):
        return pa.list_(pa.list_(pa.list_(pa.float64())))
    return pa.list_(pa.float64())


def episodes_schema(features: dict[str, dict]) -> pa.Schema:
    """Arrow schema of meta/episodes files: bookkeeping, file pointers, per-episode stats."""
    fields = [
        pa.field("episode_index", pa.int64()),
        pa.field("tasks", pa.list_(pa.string())),
        pa.field("length", pa.int64()),
        pa.field("data/chunk_index", pa.int64()),
        pa.field("data/file_index", pa.int64()),
        pa.field("dataset_from_index", pa.int64()),
        pa.field("dataset_to_index", pa.int64()),
    ]
    for vk in video_keys(features):
        fields += [
            pa.field(f"videos/{vk}/chunk_index", pa.int64()),
            pa.field(f"videos/{vk}/file_index", pa.int64()),
            pa.field(f"videos/{vk}/from_timestamp", pa.float64()),
            pa.field(f"videos/{vk}/to_timestamp", pa.float64()),
        ]
    for fk, feat in features.items():
        for sk in STAT_KEYS:
            fields.append(pa.field(f"stats/{fk}/{sk}", _stat_type(feat, sk)))
    fields += [
        pa.field("meta/episodes/chunk_index", pa.int64()),
        pa.field("meta/episodes/file_index", pa.int64()),
        # kerchief's own provenance columns (LeRobot ignores unknown episode columns).
        pa.field("kerchief/session", pa.string()),
        pa.field("kerchief/session_path", pa.string()),
        pa.field("kerchief/strategy", pa.string()),
    ]
    return pa.schema(fields)


def chunk_file(n: int) -> tuple[int, int]:
    """(chunk_index, file_index) of the n-th file of a kind (CHUNKS_SIZE files per chunk)."""
    return n // CHUNKS_SIZE, n % CHUNKS_SIZE
