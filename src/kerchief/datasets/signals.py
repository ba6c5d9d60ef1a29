"""The numeric features of an episode, from the metrics table, with nothing non-finite left.

A frame can lack a signal: before the first wrist sample, across a CAN gap, or a mask that
gave no area (the metrics table has NaN there). A policy trained on one NaN row learns NaN,
so an export never writes one. Two rules, chosen per dataset (``--missing``):

* ``drop`` (default): such frames are left out of the episode. The episode's
  ``frame_index`` and ``timestamp`` stay consecutive (its videos hold only the exported
  frames); ``session_frame_index`` and ``capture_t_ns`` still name the original frame.
* ``fill``: each missing value holds the last valid value of its column (frames before the
  first valid one take that first value), and the feature ``signal_valid`` says, per
  frame and feature, whether the value was measured (True) or filled (False).

A session with a signal missing in every frame is refused: there is nothing to learn from.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kerchief.datasets import lerobot_format as fmt
from kerchief.datasets.session_input import column
from kerchief.errors import ConfigError, DataError

MISSING_MODES: tuple[str, ...] = ("drop", "fill")

# feature -> its metrics columns, in vector order
FEATURE_COLUMNS: dict[str, tuple[str, ...]] = {
    fmt.STATE_KEY: fmt.STATE_COLUMNS,
    fmt.ACTION_KEY: fmt.ACTION_COLUMNS,
    fmt.UNFOLDING_KEY: ("unfolding",),
    fmt.AREA_KEY: ("area_m2",),
}
_WHY = {
    fmt.STATE_KEY: "no wrist state: record with CAN or attach a log (kerchief import can)",
    fmt.ACTION_KEY: "no motor commands: record with CAN or attach a log (kerchief import can)",
    fmt.UNFOLDING_KEY: "no frame has a cloth mask with valid depth",
    fmt.AREA_KEY: "no frame has a cloth mask with valid depth",
}


@dataclass
class Signals:
    values: dict[str, np.ndarray]  # feature -> (rows, dim) float32, finite where ``keep``
    valid: np.ndarray  # (rows, features) bool: the value is measured, not filled
    keep: np.ndarray  # (rows,) bool: the row may go into the episode

    def missing_counts(self, rows: np.ndarray) -> dict[str, int]:
        """Per feature, how many of ``rows`` lack a measured value (features with any)."""
        counts = (~self.valid[rows]).sum(axis=0) if len(rows) else np.zeros(len(self.values))
        return {k: int(c) for k, c in zip(self.values, counts, strict=True) if c}


def check_missing_mode(mode: str) -> str:
    if mode not in MISSING_MODES:
        raise ConfigError(f"--missing must be one of {', '.join(MISSING_MODES)}, got {mode!r}")
    return mode


def hold_last(values: np.ndarray) -> np.ndarray:
    """Each non-finite entry of a (rows, dim) array takes the last finite value above it in
    its column (the first finite value where none is above). Columns with none stay."""
    out = values.copy()
    rows = np.arange(len(values))
    for j in range(values.shape[1]):
        ok = np.isfinite(values[:, j])
        if not ok.any():
            continue
        src = np.maximum.accumulate(np.where(ok, rows, -1))
        src[src < 0] = np.flatnonzero(ok)[0]
        out[:, j] = values[src, j]
    return out


def read_signals(
    metrics: pd.DataFrame,
    mode: str,
    where: os.PathLike | str,
    why: Callable[[str], str] | None = None,
) -> Signals:
    """The exported features of every metrics row under rule ``mode`` ("drop" or "fill").

    Raises DataError when a feature has a column without a single finite value, saying why
    (``why(feature)``: from the session itself; default: the usual cause).
    """
    raw: dict[str, np.ndarray] = {}
    for key, cols in FEATURE_COLUMNS.items():
        with np.errstate(over="ignore"):  # beyond float32: inf, then treated as missing
            raw[key] = np.stack([column(metrics, c) for c in cols], axis=1).astype(np.float32)
        empty = [c for c, ok in zip(cols, np.isfinite(raw[key]).any(axis=0), strict=True) if not ok]
        if empty:
            raise DataError(
                f"{where}: {key} ({', '.join(empty)}) has no valid value in any frame "
                f"({why(key) if why is not None else _WHY[key]}); nothing to export"
            )
    valid = np.stack([np.isfinite(v).all(axis=1) for v in raw.values()], axis=1)
    if mode == "fill":
        values = {k: hold_last(v) for k, v in raw.items()}
        keep = np.ones(len(metrics), dtype=bool)
    else:
        values, keep = raw, valid.all(axis=1)
    return Signals(values, valid, keep)
