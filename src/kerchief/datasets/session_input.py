"""A session as export input: its manifest, its per-frame metrics table, its frames.

Export never runs processing or segmentation: it reads ``derived/metrics.parquet`` and
the stored frames. A session without metrics is refused with the command that makes them
(the export commands process such sessions first unless ``--no-process``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kerchief.capture.manifest import SessionManifest
from kerchief.capture.session_reader import SessionReader
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.safe_io import check_regular
from kerchief.types import Frame

METRICS_NAME = "metrics.parquet"
MAX_METRICS_ROWS = 50_000_000  # frames: ~19 days at 30 fps
MAX_METRICS_COLUMNS = 1_000


@dataclass
class SessionInput:
    path: Path
    reader: SessionReader
    metrics: pd.DataFrame  # indexed by nothing; has a frame_index column

    @property
    def manifest(self) -> SessionManifest:
        return self.reader.manifest

    @property
    def name(self) -> str:
        return self.path.resolve().name

    @property
    def fps(self) -> int:
        return integer_fps(self.manifest.camera.fps, self.path)

    @property
    def size_hw(self) -> tuple[int, int]:
        c = self.manifest.camera.color
        return c.height, c.width

    @property
    def depth_scale_m(self) -> float:
        return float(self.manifest.camera.depth_scale_m)

    def paired_frames(self) -> Iterator[tuple[Frame, int]]:
        """(frame, metrics row position) for frames that decode and have a metrics row."""
        rows = {int(fi): i for i, fi in enumerate(self.metrics["frame_index"].to_numpy())}
        for frame in self.reader.frames():
            i = rows.get(int(frame.index))
            if i is not None:
                yield frame, i


def integer_fps(fps: float, where: os.PathLike | str) -> int:
    """LeRobot stores fps as an integer and derives every timestamp from it."""
    r = round(float(fps))
    if r <= 0 or not math.isclose(float(fps), r, abs_tol=1e-6):
        raise ConfigError(
            f"{where}: camera fps {fps} is not a whole number; LeRobot datasets need an integer fps"
        )
    return int(r)


def read_metrics(path: Path) -> pd.DataFrame:
    """A session's per-frame metrics table; a damaged or foreign file is a DataError.

    Its size is checked from the parquet footer before any column is decoded, so a small
    file cannot declare its way to gigabytes; rows with a repeated frame index keep the first.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    why = check_regular(path, METRICS_NAME)
    if why:
        raise DataError(f"{path}: {why}")
    try:
        meta = pq.ParquetFile(path).metadata
        if meta.num_rows > MAX_METRICS_ROWS or meta.num_columns > MAX_METRICS_COLUMNS:
            raise DataError(
                f"{path}: {meta.num_rows} rows x {meta.num_columns} columns is not a metrics table"
            )
        table = pd.read_parquet(path)
    except (OSError, ValueError, pa.ArrowException) as err:
        if isinstance(err, DataError):
            raise
        raise DataError(
            f"{path}: unreadable ({type(err).__name__}: {' '.join(str(err).split())[:200]}); "
            "run `kerchief process` on the session again"
        ) from None
    if "frame_index" not in table.columns:
        raise DataError(f"{path}: no frame_index column (not a kerchief metrics table)")
    if not pd.api.types.is_integer_dtype(table["frame_index"]):
        raise DataError(f"{path}: frame_index is {table['frame_index'].dtype}, not integers")
    table = table.drop_duplicates("frame_index", keep="first")
    return table.sort_values("frame_index", kind="stable").reset_index(drop=True)


def open_session(path: str | os.PathLike) -> SessionInput:
    """Open a processed session for export (``derived/metrics.parquet`` must exist)."""
    root = Path(path)
    reader = SessionReader(root)
    metrics_path = reader.derived_dir / METRICS_NAME
    outside = reader.guard.problem(f"derived/{METRICS_NAME}")
    if outside:
        raise DataError(f"{root}: {outside}; refused")
    if not metrics_path.exists():
        raise ConfigError(
            f"{root}: no derived/{METRICS_NAME}; run `kerchief process {root}` first "
            "(the export commands do so unless --no-process is given)"
        )
    return SessionInput(root, reader, read_metrics(metrics_path))


def column(metrics: pd.DataFrame, name: str) -> np.ndarray:
    """A metrics column as float64; all-NaN when the table lacks it (signal not recorded)."""
    if name in metrics.columns:
        return pd.to_numeric(metrics[name], errors="coerce").to_numpy(dtype=np.float64)
    return np.full(len(metrics), np.nan)
