"""The metrics table sink: one row per frame record, as ``derived/metrics.parquet`` holds it."""

from __future__ import annotations

from typing import Any

import pandas as pd

from kerchief.types import METRICS_COLUMNS, FrameRecord


class MetricsTableSink:
    """Collects per-frame rows (small: one dict per frame); :meth:`table` gives them as the
    metrics table with the schema's columns and dtypes (the caller writes it atomically)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def write(self, record: FrameRecord) -> None:
        self.rows.append(record.values)

    def table(self) -> pd.DataFrame:
        table = pd.DataFrame(self.rows, columns=list(METRICS_COLUMNS))
        for name in ("frame_index", "t_ns", "device_t_ns", "mask_px"):
            table[name] = table[name].astype("int64")
        table["flags"] = table["flags"].astype(str)
        return table
