"""A whole session as one Rerun recording, after the fact, and reading recordings back.

:func:`write_session_rrd` is what ``kerchief process --rrd`` calls: from the records of
the pipeline or, when those are gone, from ``derived/metrics.parquet``, ``derived/masks``
and the session's own image files (logged as they are, without re-encoding).
:func:`read_rrd` reads a recording back with Rerun's own reader (``rerun.chunk.RrdReader``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.capture.session_reader import SessionReader
from kerchief.errors import DataError, SessionError
from kerchief.sinks.rerun_sink import RerunSink
from kerchief.types import METRICS_COLUMNS, Frame, FrameRecord, SessionContext

RRD_NAME = "session.rrd"


def write_session_rrd(
    session_dir: str | os.PathLike,
    records: Iterable[FrameRecord] | None = None,
    *,
    metrics: pd.DataFrame | None = None,
    out: str | os.PathLike | None = None,
    images: bool = True,
) -> Path:
    """Write ``derived/session.rrd`` (or ``out``) with every series sent as columns.

    ``records``: the pipeline's records (masks and simulated cloth included). Without them,
    ``metrics`` (default: the session's ``derived/metrics.parquet``) gives the values and
    the images come from the session folder.
    """
    reader = SessionReader(session_dir)
    target = Path(out) if out is not None else reader.derived_dir / RRD_NAME
    context = SessionContext(str(session_dir), reader.manifest, float(reader.manifest.camera.fps))
    if records is None:
        table = _metrics_table(reader) if metrics is None else metrics
        records = _records_from_files(reader, table, images)
    sink = RerunSink(target, columns=True, images=images)
    sink.open(context)
    try:
        for record in records:
            sink.write(record)
    except BaseException:
        sink.abort()
        raise
    sink.close()
    return target


def _metrics_table(reader: SessionReader) -> pd.DataFrame:
    path = reader.derived_dir / "metrics.parquet"
    if not path.exists():
        raise SessionError(
            f"{reader.root}: no derived/metrics.parquet; run 'kerchief process' first"
        )
    return pd.read_parquet(path)


def _records_from_files(
    reader: SessionReader, table: pd.DataFrame, images: bool
) -> Iterator[FrameRecord]:
    missing = [c for c in ("frame_index", "t_ns", "unfolding") if c not in table.columns]
    if missing:
        raise DataError(f"metrics table lacks columns {missing}")
    masks = _MaskCursor(reader) if images else None
    rows = {int(r.index): r for r in reader.index_rows()}
    empty = np.zeros((0, 0), np.uint8)
    for values in table.to_dict("records"):
        index = int(values["frame_index"])
        values = {k: values.get(k, np.nan) for k in METRICS_COLUMNS} | values
        extras: dict[str, Any] = {}
        row = rows.get(index)
        if images and row is not None:
            extras = {
                "color_file": reader.root / row.color_file,
                "depth_file": reader.root / row.depth_file,
            }
        frame = Frame(index, int(values["t_ns"]), empty, empty)
        mask = masks.at(index) if masks is not None else None
        yield FrameRecord(frame, values, mask=mask, extras=extras)


class _MaskCursor:
    """The stored masks, read chunk by chunk as the (frame-ordered) table asks for them, so a
    long session never holds more than one chunk; an unreadable chunk ends the masks."""

    def __init__(self, reader: SessionReader) -> None:
        from kerchief.sinks.mask_store import MANIFEST, iter_masks

        folder = reader.derived_dir / "masks"
        self._masks = iter_masks(folder) if (folder / MANIFEST).exists() else iter(())
        self._next: tuple[int, np.ndarray] | None = None
        self._advance()

    def _advance(self) -> None:
        try:
            index, _, mask = next(self._masks)
            self._next = (index, mask)
        except (StopIteration, DataError):
            self._next = None

    def at(self, index: int) -> np.ndarray | None:
        while self._next is not None and self._next[0] < index:
            self._advance()
        if self._next is not None and self._next[0] == index:
            return self._next[1]
        return None


# -- reading back ------------------------------------------------------------------------
def read_rrd(path: str | os.PathLike) -> dict[str, list[Any]]:
    """Chunks of the first recording in a ``.rrd``, grouped by entity path (no leading '/')."""
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise SessionError(f"{path}: no such recording")
    try:
        with warnings.catch_warnings():  # "no footer" is reported below as unreadable
            warnings.simplefilter("ignore")
            stream = RrdReader(path).stream()
        by_entity: dict[str, list[Any]] = {}
        for chunk in stream:
            by_entity.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk)
    except (ValueError, OSError, RuntimeError) as exc:
        raise DataError(f"{path}: not a readable Rerun recording ({exc})") from exc
    return by_entity


def rrd_column(chunks: list[Any], component: str, timeline: str = "frame") -> pd.DataFrame:
    """One component of one entity as a table (time, value), sorted by ``timeline``."""
    parts = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if component not in batch.schema.names or timeline not in batch.schema.names:
            continue
        t = batch.column(timeline).to_numpy(zero_copy_only=False)
        parts.append(pd.DataFrame({timeline: t, "value": batch.column(component).to_pylist()}))
    if not parts:
        return pd.DataFrame({timeline: [], "value": []})
    return pd.concat(parts, ignore_index=True).sort_values(timeline, kind="stable")


def rrd_scalars(chunks: list[Any]) -> pd.Series:
    """A scalar series logged with ``rr.Scalars``, indexed by frame."""
    df = rrd_column(chunks, "Scalars:scalars")
    values = [
        np.nan if v is None else float(v[0] if isinstance(v, list) else v) for v in df["value"]
    ]
    return pd.Series(values, index=df["frame"].astype(np.int64).to_numpy(), name="value")
