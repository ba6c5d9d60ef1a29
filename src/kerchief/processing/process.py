"""Process one recorded session: the paper's numbers next to the simulator's prediction.

``process_session`` streams the session through :func:`kerchief.stage.measure.measure_frames` into the
sinks (metrics table, masks, optional Rerun recording) and writes, each atomically, into
``derived/``: ``metrics.parquet``, ``masks/``, ``summary.json`` and ``report/``. The
new outputs are built beside the old ones and swapped in at the end, ``summary.json``
(the completion marker with the inputs hash) last.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief import __version__
from kerchief.control.wrist_log import fingertip_tracking
from kerchief.errors import DataError
from kerchief.fileio.atomic import (
    atomic_path,
    atomic_write_json,
    output_lock,
    remove_stale_temps,
)
from kerchief.jsonable import to_jsonable
from kerchief.metrics.series import T90_MIN_HOLD_S, StayAbove, detect_steady_state, stay_above
from kerchief.processing.twin_truth import truth_summary
from kerchief.segmentation import Segmenter
from kerchief.sinks.mask_store import MaskWriter
from kerchief.sinks.metrics_table import MetricsTableSink
from kerchief.stage.options import ProcessOptions, with_rig_defaults
from kerchief.stage.prepare import PreparedSession, iter_frame_records, prepare_session

STEADY_WINDOW_S = 1.0
STEADY_TOLERANCE = 0.02
STEADY_MIN_DURATION_S = 2.0
STEADY = (STEADY_WINDOW_S, STEADY_TOLERANCE, STEADY_MIN_DURATION_S)
# A frame flagged with one of these has no usable area.
UNUSABLE_FLAGS = ("empty_mask", "no_valid_depth")


def _steady(t_ns: np.ndarray, values: np.ndarray) -> dict[str, Any]:
    ok = np.isfinite(values)
    if ok.sum() < 2:
        return {"found": False, "mean": math.nan, "cv": math.nan, "window_ns": None}
    s = detect_steady_state(t_ns[ok], values[ok], *STEADY)
    window = (s.start_t_ns, s.end_t_ns) if s.found else None
    return {"found": s.found, "mean": s.mean, "cv": s.cv, "window_ns": window}


def _t90(t_ns: np.ndarray, values: np.ndarray, t0_ns: int, min_hold_s: float) -> StayAbove:
    ok = np.isfinite(values)
    if ok.sum() == 0:
        return StayAbove(math.nan, "no usable frames")
    return stay_above(t_ns[ok], values[ok], 0.9, t0_ns=t0_ns, min_hold_s=min_hold_s)


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def summarise(
    table: pd.DataFrame, prepared: PreparedSession, t90_min_hold_s: float = T90_MIN_HOLD_S
) -> dict[str, Any]:
    """The session summary (the ``kerchief process --json`` object). ``t90_s`` is null when
    90 % was not reached and held ``t90_min_hold_s``; ``t90_reason`` then says why."""
    t = table["t_ns"].to_numpy(dtype=np.int64)
    measured = table["unfolding"].to_numpy(dtype=float)
    usable = ~table["flags"].str.contains("|".join(UNUSABLE_FLAGS), regex=True)
    measured = np.where(usable, measured, np.nan)
    t0 = prepared.drive_t0_ns if prepared.drive_t0_ns is not None else int(t[0]) if len(t) else 0
    steady = _steady(t, measured)
    t90 = _t90(t, measured, t0, t90_min_hold_s)
    summary: dict[str, Any] = {
        "frames": int(len(prepared.frame_index)),
        "frames_used": int(np.isfinite(measured).sum()),
        "unfolding_steady_mean": _finite_or_none(steady["mean"]),
        "unfolding_cv": _finite_or_none(steady["cv"]),
        "t90_s": _finite_or_none(t90.t_s),
        "t90_reason": t90.reason,
        "t90_min_hold_s": t90_min_hold_s,
        "tracking_rmse_mm": None,
        "tracking_r2": None,
        "wrist_source": None,  # joint_encoders, or motor_encoders on an ODrive-only bus
    }
    if steady["window_ns"] is not None:
        summary["steady_window_s"] = [(w - int(t[0])) * 1e-9 for w in steady["window_ns"]]
    if prepared.wrist is not None:
        tracking = fingertip_tracking(prepared.wrist, prepared.geometry)
        summary["tracking_rmse_mm"] = _finite_or_none(tracking["tracking_rmse_mm"])
        summary["tracking_r2"] = _finite_or_none(tracking["tracking_r2"])
        summary["tracking_samples"] = int(tracking["samples"])
        summary["wrist_source"] = prepared.wrist.source
    sim = table["sim_unfolding"].to_numpy(dtype=float)
    summary["sim"] = {"unfolding_steady_mean": None, "t90_s": None, "t90_reason": None}
    summary["comparison"] = {
        "unfolding_rmse": None,
        "steady_mean_diff": None,
        "t90_diff_s": None,
        "correlation": None,
    }
    if np.isfinite(sim).any():
        sim_steady = _steady(t, sim)
        sim_t90 = _t90(t, sim, t0, t90_min_hold_s)
        finals = prepared.sim["ensemble_final_unfolding"]
        summary["sim"] = {
            "unfolding_steady_mean": _finite_or_none(sim_steady["mean"]),
            "t90_s": _finite_or_none(sim_t90.t_s),
            "t90_reason": sim_t90.reason,
            "prediction": "per-time median of an ensemble of seeded rollouts",
            "model": prepared.sim.get("model"),
            "ensemble_seeds": prepared.sim["ensemble_seeds"],
            "ensemble_final_unfolding": finals,
            "ensemble_unfolded_fraction": float(np.mean(np.asarray(finals) >= 0.9)),
        }
        both = np.isfinite(sim) & np.isfinite(measured)
        comparison = summary["comparison"]
        if both.sum() >= 2:
            diff = measured[both] - sim[both]
            comparison["unfolding_rmse"] = float(np.sqrt(np.mean(diff**2)))
            if np.std(measured[both]) > 0 and np.std(sim[both]) > 0:
                comparison["correlation"] = float(np.corrcoef(measured[both], sim[both])[0, 1])
        if summary["unfolding_steady_mean"] is not None and sim_steady["found"]:
            comparison["steady_mean_diff"] = summary["unfolding_steady_mean"] - sim_steady["mean"]
        if summary["t90_s"] is not None and math.isfinite(sim_t90.t_s):
            comparison["t90_diff_s"] = summary["t90_s"] - sim_t90.t_s
    truth = truth_summary(prepared.reader.root, table, measured, STEADY)
    if truth is not None:  # a twin session: its truth beside the measurement, folds included
        summary["truth"] = truth
    flagged = table["flags"].str.len() > 0
    problems = list(prepared.reader.problems.summary()) + prepared.wrist_problems
    if prepared.timeline is not None:
        problems += prepared.timeline.problems()
    summary.update(
        {
            "frames_flagged": int(flagged.sum()),
            "duration_s": float((t[-1] - t[0]) * 1e-9) if len(t) > 1 else 0.0,
            "clock": prepared.clock.to_dict() if prepared.clock is not None else None,
            "frame_timing": prepared.timing,
            "problems": problems,
        }
    )
    return summary


def process_session(
    session_dir: str | Path,
    *,
    inputs_hash: str | None = None,
    write_report: bool = True,
    rrd: bool = False,
    on_frame: Callable[[int, int], None] | None = None,
    prebuilt_segmenter: Segmenter | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Process one session folder and return its summary (also in ``derived/summary.json``).

    ``options`` are :class:`ProcessOptions` fields. ``on_frame(done, total)`` reports
    progress. With ``rrd`` a Rerun recording ``derived/session.rrd`` is written too.
    ``prebuilt_segmenter``: one to reuse, e.g. a Ray actor's loaded model (default: one
    built from ``options``).
    """
    opts = with_rig_defaults(ProcessOptions(**options), session_dir)
    prepared = prepare_session(session_dir, opts)
    derived = prepared.reader.derived_dir
    with output_lock(derived, "session's derived/ folder"):  # one writer per session
        remove_stale_temps(derived, untagged=True)  # what a killed run left
        return _process_locked(
            session_dir, prepared, opts, inputs_hash, write_report, rrd, on_frame,
            prebuilt_segmenter,
        )  # fmt: skip


def _process_locked(
    session_dir, prepared, opts, inputs_hash, write_report, rrd, on_frame, prebuilt_segmenter
) -> dict[str, Any]:
    derived = prepared.reader.derived_dir
    total = len(prepared.frame_index)
    table_sink = MetricsTableSink()
    masks = MaskWriter(derived / "masks", meta={"segmenter": opts.segmenter})
    rerun_sink = _open_rerun_sink(prepared, derived) if rrd else None
    try:
        records = iter_frame_records(prepared, opts, segmenter=prebuilt_segmenter)
        for n, record in enumerate(records, start=1):
            table_sink.write(record)
            masks.add(record.frame.index, record.values["t_ns"], record.mask)
            if rerun_sink is not None:
                rerun_sink.write(record)
            if on_frame is not None:
                on_frame(n, total)
        if not table_sink.rows:
            raise DataError(f"{session_dir}: no frame could be read (see the session's problems)")
        masks.finish()  # the last chunk and masks.json written while the summary is built
    except BaseException:
        masks.abort()  # the old masks stay whole
        if rerun_sink is not None:
            rerun_sink.abort()  # no half recording left behind
        raise
    table = table_sink.table()
    summary = summarise(table, prepared, opts.t90_min_hold_s)
    summary["options"] = opts.to_dict()
    summary["kerchief_version"] = __version__
    summary["inputs_hash"] = inputs_hash
    controller = prepared.reader.manifest.extra.get("controller")
    if controller:  # the twin's controller: how often each limit clipped its commands
        summary["controller"] = controller
    # Swap the new outputs in. The completion marker goes first: a kill from here on leaves
    # no summary.json (so `batch --resume` processes the session again), never one whose
    # hash vouches for outputs that are half old, half new.
    (derived / "summary.json").unlink(missing_ok=True)
    masks.close()
    if rerun_sink is not None:
        rerun_sink.close()
    with atomic_path(derived / "metrics.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    if write_report:
        from kerchief.reports.session_report import write_report as write_html

        summary["report"] = str(write_html(table, summary, derived))
    # summary.json last: its presence (with the hash) marks the session as complete
    summary = to_jsonable(summary)  # what is returned equals what summary.json reads back as
    atomic_write_json(derived / "summary.json", summary)
    return summary


def _open_rerun_sink(prepared: PreparedSession, derived: Path):
    from kerchief.sinks.rerun_sink import RerunSink

    sink = RerunSink(save_path=derived / "session.rrd")
    sink.open(prepared.context)
    return sink


def process_unprocessed(
    session_dirs: list[str | Path], progress: Callable[[str], None] | None = None
) -> list[str]:
    """Process, with the default options, each session that has no ``derived/metrics.parquet``
    yet (an export reads processed sessions only); returns the ones processed now.
    ``progress(session)`` is told before each."""
    done = []
    for d in session_dirs:
        if Path(d).is_dir() and not (Path(d) / "derived" / "metrics.parquet").exists():
            if progress is not None:
                progress(str(d))
            process_session(d)
            done.append(str(d))
    return done
