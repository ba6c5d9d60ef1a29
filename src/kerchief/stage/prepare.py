"""Prepare a recorded session for the measuring stage: everything that needs whole signals.

``prepare_session`` fits the camera clock, decodes the CAN log into the wrist log, aligns
the wrist signals at the frame times (continuous signals interpolated, simulator states the
nearest within half their period) and runs the simulator on the decoded commands.
:class:`RecordedContext` hands those per-frame values to :func:`kerchief.stage.measure.
measure_frames`; :func:`iter_frame_records` streams a prepared session through it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kerchief.capture.clock import ClockFit, fit_clock, frame_timing
from kerchief.capture.rig import session_protocol
from kerchief.capture.session_reader import SessionReader
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.wrist_log import WristLog, decode_wrist_log, reference_at, unwrap_finite
from kerchief.errors import DataError
from kerchief.metrics.align import align_continuous, align_events
from kerchief.segmentation import Segmenter
from kerchief.stage.measure import Calibration, measure_frames, prefetch, registered_ahead
from kerchief.stage.options import ProcessOptions
from kerchief.stage.simulate import SIM_ENSEMBLE, simulate_recorded
from kerchief.types import Frame, FrameRecord, Intrinsics, SessionContext, WristGeometry

# A gap in the wrist log longer than this is not bridged by interpolation.
MAX_SIGNAL_GAP_NS = 100_000_000
# wrist-log column -> metrics column
_ALIGNED = {
    "cmd_alpha": "cmd_alpha_rad",
    "cmd_beta": "cmd_beta_rad",
    "meas_alpha": "meas_alpha_rad",
    "meas_beta": "meas_beta_rad",
    "joint_1": "joint_1_rad",
    "joint_2": "joint_2_rad",
    "motor_cmd_1": "motor_cmd_1_rev",
    "motor_cmd_2": "motor_cmd_2_rev",
    "motor_pos_1": "motor_pos_1_rev",
    "motor_pos_2": "motor_pos_2_rev",
    "motor_vel_1": "motor_vel_1_rev_s",
    "motor_vel_2": "motor_vel_2_rev_s",
}


@dataclass
class PreparedSession:
    """Everything about a session that is computed before frames stream."""

    reader: SessionReader
    context: SessionContext
    calibration: Calibration
    intrinsics: Intrinsics
    geometry: WristGeometry
    reference_area_m2: float
    frame_index: np.ndarray  # valid index rows, in order
    frame_t_ns: np.ndarray  # host-clock frame times from the clock fit (or arrival times)
    device_t_ns: np.ndarray
    clock: ClockFit | None
    timing: dict[str, Any]
    wrist: WristLog | None
    wrist_problems: list[str] = field(default_factory=list)
    aligned: dict[str, np.ndarray] = field(default_factory=dict)  # metrics column -> per frame
    drive_t0_ns: int | None = None  # first commanded sample: time zero of t90
    sim: dict[str, Any] | None = None

    def frame_position(self) -> dict[int, int]:
        return {int(i): k for k, i in enumerate(self.frame_index)}


def _decode_wrist(reader: SessionReader, geometry: WristGeometry) -> tuple[WristLog | None, list]:
    if not reader.can_path.exists():
        return None, ["no can.blf in the session: no commands, encoders or simulator comparison"]
    protocol = session_protocol(reader.root)  # the rig's, stored in the session (or default)
    log = decode_wrist_log(reader.can_messages(), protocol=protocol, geometry=geometry)
    problems = []
    stats = log.stats.as_dict()
    if log.stats.unknown_frames:
        problems.append(f"{log.stats.unknown_frames} CAN frames with unknown ids skipped")
    if log.stats.wrong_length_frames:
        problems.append(f"{log.stats.wrong_length_frames} CAN frames with a wrong length skipped")
    if len(log) == 0:
        problems.append(f"no joint-encoder frames decoded from can.blf ({stats})")
        return None, problems
    t = log.columns["t_ns"]
    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t) < 0):
        problems.append("CAN log timestamps go backwards; sorted by time")
    cols = {k: v[order] for k, v in log.columns.items()}
    keep = np.concatenate([[True], np.diff(cols["t_ns"]) > 0])
    if not keep.all():
        problems.append(f"{int((~keep).sum())} encoder frames with repeated timestamps dropped")
    kept = {k: v[keep] for k, v in cols.items()}
    return WristLog(kept, log.stats, log.reference, source=log.source), problems


def prepare_session(session_dir: str | Path, options: ProcessOptions) -> PreparedSession:
    reader = SessionReader(session_dir)
    manifest = reader.manifest
    intrinsics = manifest.camera.color_intrinsics()
    geometry = manifest.wrist.to_geometry()
    index, device, host = reader.timestamps()
    if len(index) == 0:
        raise DataError(f"{session_dir}: the session has no readable frames in frames.csv")
    clock = None
    frame_t = host
    if len(index) >= 2 and np.all(device >= 0):
        clock = fit_clock(device, host)
        frame_t = clock.to_host_ns(device)
        if np.any(np.diff(frame_t) <= 0):  # device clock unusable: fall back to arrival times
            clock, frame_t = None, host
    # fitted times are the earliest arrival; exposure happened a known latency earlier
    calibration = Calibration.from_manifest(manifest)
    frame_t = np.asarray(frame_t, dtype=np.int64) - calibration.latency_ns
    timing = frame_timing(device, manifest.camera.fps).to_dict() if len(device) > 1 else {}
    context = SessionContext(str(session_dir), manifest, float(manifest.camera.fps))
    prepared = PreparedSession(
        reader=reader,
        context=context,
        calibration=calibration,
        intrinsics=intrinsics,
        geometry=geometry,
        reference_area_m2=float(manifest.handkerchief.unfolded_area_m2),
        frame_index=index,
        frame_t_ns=np.asarray(frame_t, dtype=np.int64),
        device_t_ns=device,
        clock=clock,
        timing=timing,
        wrist=None,
    )
    prepared.wrist, prepared.wrist_problems = _decode_wrist(reader, geometry)
    if prepared.wrist is not None:
        _align_wrist(prepared)
        if options.simulate:
            _simulate(prepared, options.seed, options.sim_params)
    return prepared


_WRAPPING = ("cmd_alpha", "meas_alpha")  # phase-like angles: unwrap before interpolating


def _align_wrist(p: PreparedSession) -> None:
    c = p.wrist.columns
    t = c["t_ns"]
    has_reference = p.wrist.reference is not None
    for src, dst in _ALIGNED.items():
        if has_reference and src in ("cmd_alpha", "cmd_beta"):
            continue  # taken from the reference frames below, not held between them
        values = unwrap_finite(c[src]) if src in _WRAPPING else c[src]
        p.aligned[dst] = align_continuous(t, values, p.frame_t_ns, MAX_SIGNAL_GAP_NS)
    if has_reference:
        cmd_alpha, cmd_beta = reference_at(p.wrist, p.frame_t_ns)
        p.aligned["cmd_alpha_rad"], p.aligned["cmd_beta_rad"] = cmd_alpha, cmd_beta
    for name in ("cmd_alpha_rad", "meas_alpha_rad"):
        p.aligned[name] = np.angle(np.exp(1j * p.aligned[name]))  # back to (-pi, pi]
    cmd = fingertip_position_m(p.aligned["cmd_alpha_rad"], p.aligned["cmd_beta_rad"], p.geometry)
    meas = fingertip_position_m(p.aligned["meas_alpha_rad"], p.aligned["meas_beta_rad"], p.geometry)
    for k, axis in enumerate("xyz"):
        p.aligned[f"cmd_tip_{axis}_m"] = cmd[:, k]
        p.aligned[f"meas_tip_{axis}_m"] = meas[:, k]
    p.aligned["tracking_error_mm"] = 1e3 * np.linalg.norm(cmd - meas, axis=1)
    commanded = np.isfinite(c["cmd_alpha"]) & np.isfinite(c["cmd_beta"])
    if commanded.any():
        p.drive_t0_ns = int(t[np.flatnonzero(commanded)[0]])


def commanded_path(p: PreparedSession) -> tuple[np.ndarray, np.ndarray] | None:
    """The decoded commands as the simulator's drive: host ns and the fingertip path in the
    rotation plane (n, 2) metres; None without at least two commanded samples."""
    if p.wrist is None:
        return None
    c = p.wrist.reference if p.wrist.reference is not None else p.wrist.columns
    ok = np.isfinite(c["cmd_alpha"]) & np.isfinite(c["cmd_beta"])
    if ok.sum() < 2:
        return None
    tip = fingertip_position_m(c["cmd_alpha"][ok], c["cmd_beta"][ok], p.geometry)
    return c["t_ns"][ok], tip[:, :2]


def measured_path(p: PreparedSession) -> tuple[np.ndarray, np.ndarray] | None:
    """The fingertip path the joint encoders measured, like :func:`commanded_path`: the path
    the cloth actually followed (for calibrating the cloth apart from the wrist's tracking)."""
    if p.wrist is None:
        return None
    c = p.wrist.columns
    ok = np.isfinite(c["meas_alpha"]) & np.isfinite(c["meas_beta"])
    if ok.sum() < 2:
        return None
    tip = fingertip_position_m(c["meas_alpha"][ok], c["meas_beta"][ok], p.geometry)
    return c["t_ns"][ok], tip[:, :2]


def session_sim_params(p: PreparedSession, model: dict | None = None):
    """The reference scene with this session's cloth size, or a fitted ``model`` on it
    (:func:`kerchief.stage.sim_model.sim_model`)."""
    from kerchief.sim import SimParams

    base = SimParams(tip_radius_m=float(p.context.manifest.handkerchief.tip_radius_m))
    return base.with_(**model["params"]) if model else base


def _simulate(p: PreparedSession, seed: int, model: dict | None = None) -> None:
    """The simulator on the decoded commands (the fingertip path in the rotation plane),
    as an ensemble: see :func:`kerchief.stage.simulate.simulate_recorded`."""
    path = commanded_path(p)
    if path is None:
        return
    t, tip_xy = path
    params = session_sim_params(p, model)
    out = simulate_recorded(
        t, tip_xy, p.frame_t_ns, params=params, seed=seed, ensemble=SIM_ENSEMBLE
    )
    result = out["result"]
    # the drawn rollout's state nearest each frame, within half its sampling period
    sample_ns = int(t[0]) + np.rint(np.asarray(result.t_s) * 1e9).astype(np.int64)
    half_period_ns = int(np.median(np.diff(sample_ns)) // 2) if len(sample_ns) > 1 else 0
    nearest = align_events(sample_ns, p.frame_t_ns, half_period_ns)
    inside = np.isfinite(out["frame_unfolding"])
    p.sim = {
        "t0_ns": int(t[0]),
        "frame_unfolding": out["frame_unfolding"],
        "positions_m": result.positions_m,
        "contact_m": result.contact_m,
        "nearest": np.where(inside, nearest, -1),
        "ensemble_seeds": out["seeds"],
        "ensemble_final_unfolding": out["final_unfolding"],
        "drawn_seed": out["drawn_seed"],
        "model": model or {"source": "reference scene", "params": {}},
    }


class RecordedContext:
    """A prepared session's per-frame time, aligned wrist signals and simulator prediction."""

    def __init__(self, prepared: PreparedSession) -> None:
        self.prepared = prepared
        self.position = prepared.frame_position()
        self.origin_ns: int | None = int(prepared.frame_t_ns[0])

    def time_ns(self, frame: Frame) -> int | None:
        k = self.position.get(frame.index)
        return None if k is None else int(self.prepared.frame_t_ns[k])

    def signals(self, frame: Frame, t_ns: int) -> dict[str, float]:
        k = self.position[frame.index]
        return {name: float(series[k]) for name, series in self.prepared.aligned.items()}

    def simulated(self, frame: Frame, t_ns: int) -> tuple[float, Any, Any] | None:
        sim = self.prepared.sim
        if sim is None:
            return None
        k = self.position[frame.index]
        j = int(sim["nearest"][k])
        positions = sim["positions_m"][j] if j >= 0 else None
        contact = sim["contact_m"][j] if j >= 0 else None
        return float(sim["frame_unfolding"][k]), positions, contact


def iter_frame_records(
    prepared: PreparedSession,
    options: ProcessOptions,
    frames: Iterable[Frame] | None = None,
    on_frame: Callable[[int], None] | None = None,
    segmenter: Segmenter | None = None,
) -> Iterator[FrameRecord]:
    """A prepared session's frames (default: all of them, decoded ahead in a thread) through
    the measuring stage, one record per frame."""
    if frames is None:  # decode and register ahead in a thread
        frames = prefetch(registered_ahead(prepared.reader.frames(), prepared.calibration, options))
    source = frames
    return measure_frames(
        source,
        RecordedContext(prepared),
        prepared.calibration,
        options,
        segmenter=segmenter,
        num_frames=len(prepared.frame_index),
        problems=prepared.reader.problems,
        on_frame=on_frame,
    )
