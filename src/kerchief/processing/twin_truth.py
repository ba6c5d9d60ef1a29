"""A twin session's truth beside its measurement: ``summary["truth"]`` of ``process``.

A session the synthetic twin recorded carries ``truth/frames.csv`` (what really happened,
:mod:`kerchief.twin.truth`). Processing it puts the truth next to the measured numbers, on
the same frames and through the same steady-state detector, so the report shows how far
the camera's number is from the truth, and above all when the cloth folded over itself
(``folded``: the truth's fan covers more than 1 % of the unfolded area twice). The
measurement itself has no fold flag (docs/design-deviations.md): a folded state is
visible where a truth exists.
A truth file that cannot be read is a problem of the summary, never a failed process.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.errors import SessionError
from kerchief.fileio.safe_io import PathGuard, check_regular, read_bounded
from kerchief.metrics.series import detect_steady_state

MAX_TRUTH_BYTES = 512 * 1024 * 1024

MEASURED_FOLD_SIGNAL = (
    "none: the camera's area is the union the truth defines, and no fold detector from the "
    "measurement exists yet (docs/design-deviations.md)"
)


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def truth_summary(
    session_dir: str | Path,
    table: pd.DataFrame,
    measured: np.ndarray,
    steady: tuple[float, float, float],
) -> dict[str, Any] | None:
    """The truth block for a twin session (None without ``truth/frames.csv``): frames
    compared, folded frames (count, share, first/last time after the first frame), the
    truth's steady unfolding over the same frames (``steady``: the detector's window_s,
    tolerance and min duration) and the median |measured - truth| unfolding, over all
    compared frames and over the folded ones. ``measured``: the usable unfolding per row."""
    rel = "truth/frames.csv"
    path = Path(session_dir) / rel
    if not os.path.lexists(path):
        return None
    why = PathGuard(session_dir).problem(rel) or check_regular(path, rel)
    try:
        if why:
            raise SessionError(why)
        data = read_bounded(path, MAX_TRUTH_BYTES, rel)
        truth = pd.read_csv(io.BytesIO(data), usecols=["index", "unfolding", "folded"])
        truth = truth.drop_duplicates("index").set_index("index")
    except (OSError, ValueError, KeyError, SessionError) as exc:
        return {"problem": f"{rel} not read: {' '.join(str(exc).split())[:160]}"}
    idx = table["frame_index"].to_numpy(dtype=np.int64)
    have = np.isin(idx, truth.index.to_numpy())
    t = table["t_ns"].to_numpy(dtype=np.int64)[have]
    rows = truth.loc[idx[have]]
    u_true = rows["unfolding"].to_numpy(dtype=float)
    fold = rows["folded"].to_numpy() == 1
    err = np.abs(np.asarray(measured, dtype=float)[have] - u_true)
    ok = np.isfinite(u_true)
    s = detect_steady_state(t[ok], u_true[ok], *steady) if ok.sum() >= 2 else None
    t0 = int(table["t_ns"].iloc[0]) if len(table) else 0
    folded_t = (t[fold] - t0) * 1e-9
    return {
        "frames": int(have.sum()),
        "folded_frames": int(fold.sum()),
        "folded_fraction": float(fold.mean()) if fold.size else 0.0,
        "folded_window_s": [float(folded_t[0]), float(folded_t[-1])] if fold.any() else None,
        "unfolding_steady_mean": _finite(s.mean) if s is not None and s.found else None,
        "median_abs_unfolding_error": _finite(np.nanmedian(err))
        if np.isfinite(err).any()
        else None,
        "median_abs_unfolding_error_folded": (
            _finite(np.nanmedian(err[fold])) if np.isfinite(err[fold]).any() else None
        ),
        "measured_fold_signal": MEASURED_FOLD_SIGNAL,
    }
