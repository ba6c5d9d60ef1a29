"""Write one session as one LeRobot episode: its data file, its videos, its statistics.

Streaming: frames are read, encoded and written in batches, so memory stays flat for
sessions of any length. Frames without a valid signal are left out or filled
(datasets/signals.py) before anything of them is written, so the videos, the data file and
the statistics all hold exactly the exported frames. Each episode gets its own data file and video files (file n of
a kind is episode n), so appending never rewrites an existing file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kerchief.datasets import lerobot_format as fmt
from kerchief.datasets.session_input import SessionInput
from kerchief.datasets.signals import Signals, read_signals
from kerchief.datasets.stats import HistogramStats, Stats, vector_stats
from kerchief.datasets.video import VideoStreamWriter
from kerchief.errors import DataError

ROWS_PER_BATCH = 128


@dataclass
class EpisodeResult:
    row: dict[str, Any]  # the episodes-table row (without meta/episodes/* pointers)
    stats: dict[str, Stats]
    length: int
    skipped_frames: int  # frames that do not decode or have no metrics row
    dropped_frames: int = 0  # frames left out for a missing signal (--missing drop)
    missing_counts: dict[str, int] = field(default_factory=dict)  # per feature, dropped or filled


def depth_to_mm(depth: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Session depth units -> uint16 millimetres (identity for the usual 1 mm scale)."""
    if abs(depth_scale_m - 0.001) < 1e-12:
        return depth
    mm = np.rint(depth.astype(np.float64) * (depth_scale_m * 1000.0))
    return np.clip(mm, 0, 65535).astype(np.uint16)


def depth_to_gray8(depth_mm: np.ndarray) -> np.ndarray:
    """Millimetre depth -> (H, W, 3) uint8 for --depth rgb: 1 at the near limit to 255 at
    the far limit (linear, clipped), 0 where depth is invalid (0)."""
    near, far = fmt.DEPTH_RGB_NEAR_M * 1000.0, fmt.DEPTH_RGB_FAR_M * 1000.0
    d = np.clip(depth_mm.astype(np.float32), near, far)
    gray = np.rint(1.0 + (d - near) * (254.0 / (far - near))).astype(np.uint8)
    gray[depth_mm == 0] = 0
    return np.repeat(gray[..., None], 3, axis=2)


def write_episode(
    root: Path,
    session: SessionInput,
    features: dict[str, dict],
    episode_index: int,
    from_index: int,
    task: str,
    task_index: int,
    fps: int,
    color_codec: fmt.VideoCodec,
    on_frame: Callable[[int], None] | None = None,
) -> EpisodeResult:
    height, width = features[fmt.COLOR_KEY]["shape"][:2]
    depth_mode = fmt.depth_mode_of(features)
    fill = fmt.missing_mode_of(features) == "fill"
    chunk, file = fmt.chunk_file(episode_index)
    data_path = root / fmt.DATA_PATH.format(chunk_index=chunk, file_index=file)
    data_path.parent.mkdir(parents=True, exist_ok=True)

    def video_path(key: str) -> Path:
        return root / fmt.VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)

    m = session.metrics
    signals = read_signals(m, "fill" if fill else "drop", session.path)

    schema = fmt.data_schema(features)
    writers: dict[str, VideoStreamWriter] = {
        fmt.COLOR_KEY: VideoStreamWriter(video_path(fmt.COLOR_KEY), color_codec, width, height, fps)
    }
    if depth_mode == "video":
        writers[fmt.DEPTH_KEY] = VideoStreamWriter(
            video_path(fmt.DEPTH_KEY), fmt.DEPTH_CODEC, width, height, fps
        )
    elif depth_mode == "rgb":
        writers[fmt.DEPTH_KEY] = VideoStreamWriter(
            video_path(fmt.DEPTH_KEY), color_codec, width, height, fps
        )
    color_hist = HistogramStats(3, 256, scale=255.0)
    if depth_mode == "rgb":
        depth_hist = HistogramStats(3, 256, scale=255.0)
    else:
        depth_hist = HistogramStats(1, 65536, scale=1.0)
    dropped: list[int] = []  # metrics rows of frames left out for a missing signal
    png_params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    positions: list[int] = []
    capture_ns: list[int] = []
    session_index: list[int] = []
    batch: dict[str, list] = {k: [] for k in schema.names}
    pq_writer = pq.ParquetWriter(str(data_path), schema, compression="snappy")
    ok = False
    try:
        for frame, pos in session.paired_frames():
            if frame.color.shape[:2] != (height, width):
                raise DataError(
                    f"{session.path}: frame {frame.index} is {frame.color.shape[:2]}, "
                    f"the dataset's images are {(height, width)}"
                )
            if not signals.keep[pos]:
                dropped.append(pos)
                continue
            k = len(positions)
            positions.append(pos)
            capture_ns.append(int(frame.t_ns))
            session_index.append(int(frame.index))
            writers[fmt.COLOR_KEY].write_rgb(frame.color)
            color_hist.update(frame.color)
            if depth_mode != "none":
                depth_mm = depth_to_mm(frame.depth, session.depth_scale_m)
                if depth_mode == "rgb":
                    gray = depth_to_gray8(depth_mm)
                    depth_hist.update(gray)
                    writers[fmt.DEPTH_KEY].write_rgb(gray)
                else:
                    depth_hist.update(depth_mm)
                if depth_mode == "video":
                    writers[fmt.DEPTH_KEY].write_depth_mm(depth_mm)
                elif depth_mode == "image":
                    ok_png, buf = cv2.imencode(".png", depth_mm, png_params)
                    if not ok_png:
                        raise DataError(f"{session.path}: frame {frame.index}: PNG encoding failed")
                    batch[fmt.DEPTH_KEY].append({"bytes": buf.tobytes(), "path": None})
            _append_row(
                batch, k, pos, frame, signals, fill, fps, episode_index, from_index, task_index
            )
            if len(batch["index"]) >= ROWS_PER_BATCH:
                _flush(pq_writer, schema, batch)
            if on_frame is not None:
                on_frame(k + 1)
        _flush(pq_writer, schema, batch)
        durations = {key: w.close() for key, w in writers.items()}
        ok = True
    finally:
        pq_writer.close()
        if not ok:
            for w in writers.values():
                w.abort()
            data_path.unlink(missing_ok=True)

    n = len(positions)
    if n == 0:
        data_path.unlink(missing_ok=True)
        for w in writers.values():
            w.path.unlink(missing_ok=True)
        why = f" ({len(dropped)} left out for missing signals)" if dropped else ""
        raise DataError(
            f"{session.path}: no frame has readable images, a metrics row and valid "
            f"signals{why}; nothing to export"
        )
    pos_arr = np.asarray(positions)
    stats: dict[str, Stats] = {fmt.COLOR_KEY: color_hist.stats()}
    if depth_mode != "none":
        stats[fmt.DEPTH_KEY] = depth_hist.stats()
    vectors = {k: v[pos_arr] for k, v in signals.values.items()}
    if fill:
        vectors[fmt.VALID_KEY] = signals.valid[pos_arr]
    frame_idx = np.arange(n)
    columns = {
        **vectors,
        fmt.CAPTURE_TIME_KEY: np.asarray(capture_ns, dtype=np.int64),
        fmt.SESSION_FRAME_KEY: np.asarray(session_index, dtype=np.int64),
        "timestamp": (frame_idx / fps).astype(np.float32),
        "frame_index": frame_idx,
        "episode_index": np.full(n, episode_index),
        "index": from_index + frame_idx,
        "task_index": np.full(n, task_index),
    }
    for key, values in columns.items():
        stats[key] = vector_stats(values)
    row: dict[str, Any] = {
        "episode_index": episode_index,
        "tasks": [task],
        "length": n,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": from_index,
        "dataset_to_index": from_index + n,
        "kerchief/session": session.name,
        "kerchief/session_path": str(session.path.resolve()),
        "kerchief/strategy": session.manifest.strategy.name,
    }
    for key, duration in durations.items():
        row[f"videos/{key}/chunk_index"] = chunk
        row[f"videos/{key}/file_index"] = file
        row[f"videos/{key}/from_timestamp"] = 0.0
        row[f"videos/{key}/to_timestamp"] = float(duration)
    for key, st in stats.items():
        for sk, value in st.items():
            row[f"stats/{key}/{sk}"] = np.asarray(value).tolist()
    # per feature, frames (that decode) whose value was missing: filled, or dropped
    missing = signals.missing_counts(pos_arr if fill else np.asarray(dropped, dtype=np.int64))
    skipped = int(len(m) - n - len(dropped))
    return EpisodeResult(row, stats, n, skipped, len(dropped), missing)


def _append_row(
    batch, k, pos, frame, signals: Signals, fill, fps, episode_index, from_index, task_index
) -> None:
    for key, values in signals.values.items():
        v = values[pos]
        batch[key].append(v[0] if len(v) == 1 else v)
    if fill:
        batch[fmt.VALID_KEY].append(signals.valid[pos])
    batch[fmt.CAPTURE_TIME_KEY].append(int(frame.t_ns))
    batch[fmt.SESSION_FRAME_KEY].append(int(frame.index))
    batch["timestamp"].append(np.float32(k / fps))
    batch["frame_index"].append(k)
    batch["episode_index"].append(episode_index)
    batch["index"].append(from_index + k)
    batch["task_index"].append(task_index)


def _flush(writer: pq.ParquetWriter, schema: pa.Schema, batch: dict[str, list]) -> None:
    if not batch["index"]:
        return
    arrays = []
    for f in schema:
        values = batch[f.name]
        if pa.types.is_fixed_size_list(f.type):
            dtype = f.type.value_type.to_pandas_dtype()
            flat = np.concatenate([np.asarray(v, dtype=dtype) for v in values])
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(flat), f.type.list_size))
        else:
            arrays.append(pa.array(values, type=f.type))
    writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
    for values in batch.values():
        values.clear()
