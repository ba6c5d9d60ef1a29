"""Decode CAN traffic (python-can Messages or any python-can log file) into the wrist log.

The log is columnar (DESIGN.md, core types): :data:`kerchief.types.WRIST_LOG_COLUMNS`
plus :data:`EXTRA_COLUMNS`. By default there is one row per joint-encoder frame (the
measurement clock); every other column holds the latest value seen on the bus before that
frame (NaN until the first one). ``rows="all"`` gives one row per decoded frame instead.

cmd_alpha / cmd_beta are the high level's joint-space reference, from the controller's
``Wrist_Reference`` frame. A bus without that frame (another controller) gets them from
the motor commands instead: motor_cmd_alpha / motor_cmd_beta, the joint angles the two
motor position commands imply through the tendon kinematics (clipping and feedback
corrections included), are always there. meas_alpha / meas_beta come from the encoders.

A bus with ODrive traffic only (no joint-encoder frame at all) still gives a log: one row
per pair of ``Get_Encoder_Estimates`` frames (a row once both motors have reported since
the last one, at the later frame's time), meas_alpha / meas_beta from the motor positions
through the spool radius and the tendon map (:func:`motor_joint_angles`; tendon stretch
and backlash are invisible to it), joint_1 / joint_2 NaN, and ``WristLog.source`` is
``"motor_encoders"`` (``"joint_encoders"`` otherwise).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from kerchief.control import can_rows
from kerchief.control.bulk_decode import CanColumns, decode_columns
from kerchief.control.kinematics import (
    fingertip_position_m,
    joint_angles_from_tendons,
    joints_from_encoder_angles,
    tendon_from_motor_revolutions,
)
from kerchief.control.protocol import DecodeStats, WristProtocol
from kerchief.errors import DataError
from kerchief.metrics.tracking import r2, rmse_euclidean
from kerchief.types import WRIST_LOG_COLUMNS, WristGeometry

EXTRA_COLUMNS: tuple[str, ...] = (
    "motor_pos_1",
    "motor_pos_2",
    "motor_vel_1",
    "motor_vel_2",
    "meas_alpha",
    "meas_beta",
    "motor_cmd_alpha",
    "motor_cmd_beta",
)
LOG_COLUMNS = WRIST_LOG_COLUMNS + EXTRA_COLUMNS
SOURCE_JOINT_ENCODERS = "joint_encoders"
SOURCE_MOTOR_ENCODERS = "motor_encoders"  # no joint encoders on the bus: motor-derived angles
# Columns read straight off the bus (the rest are derived after decoding).
BUS_COLUMNS = (
    "cmd_alpha",
    "cmd_beta",
    "motor_cmd_1",
    "motor_cmd_2",
    "joint_1",
    "joint_2",
) + EXTRA_COLUMNS[:4]


@dataclass
class WristLog:
    columns: dict[str, np.ndarray]
    stats: DecodeStats
    # The high level's reference at its own frames' times (t_ns, cmd_alpha, cmd_beta), so
    # it can be interpolated at encoder times instead of held (a held reference lags by up
    # to one control period, ~2.5 mm at the paper's spin speed). None without such frames.
    reference: dict[str, np.ndarray] | None = None
    # decoded frames whose timestamp was before the previous one's (sorted before decoding)
    reordered: int = 0
    bad_timestamps: int = 0  # frames dropped for a non-finite or out-of-range timestamp
    source: str = SOURCE_JOINT_ENCODERS  # where meas_alpha / meas_beta come from

    def __len__(self) -> int:
        return len(self.columns["t_ns"])

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.columns)


def decode_wrist_log(
    messages: Iterable[can.Message],
    protocol: WristProtocol | None = None,
    geometry: WristGeometry | None = None,
    motor_zero_rev: tuple[float, float] = (0.0, 0.0),
    rows: str = "encoder",
) -> WristLog:
    """Columns of the wrist log from a message sequence; unknown ids and bad lengths counted."""
    stats = DecodeStats()
    cols = decode_columns(protocol or WristProtocol(), messages, stats)
    return wrist_log_from_columns(cols, stats, geometry, motor_zero_rev, rows)


def wrist_log_from_columns(
    cols: CanColumns,
    stats: DecodeStats,
    geometry: WristGeometry | None = None,
    motor_zero_rev: tuple[float, float] = (0.0, 0.0),
    rows: str = "encoder",
) -> WristLog:
    """:func:`decode_wrist_log` of frames decoded already (:func:`decode_columns`, in file
    order; ``stats`` its counts): a session decodes its log once, for this and the replay."""
    if rows not in ("encoder", "all"):
        raise DataError(f"rows must be 'encoder' or 'all', got {rows!r}")
    g = geometry or WristGeometry()
    backwards = int(np.count_nonzero(np.diff(cols.t_ns) < 0))
    if backwards:  # "latest value before a frame" means by time, not by file position
        cols = cols.take(np.argsort(cols.t_ns, kind="stable"))
    current = dict.fromkeys(BUS_COLUMNS, np.nan)
    bus = can_rows.forward_filled(cols, current, BUS_COLUMNS)
    is_ref = cols.carries("cmd_alpha") & cols.carries("cmd_beta")
    encoder = cols.carries("joint_1")
    saw = np.logical_or.accumulate(encoder) if len(cols) else encoder
    at = np.arange(len(cols)) if rows == "all" else np.flatnonzero(encoder)
    # rows at motor-estimate frames, used when no encoder frame came
    motor_at = (
        np.zeros(0, np.int64) if rows == "all" else can_rows.motor_pair_rows(cols, set(), saw)
    )
    saw_encoder = bool(saw.any())
    source = SOURCE_JOINT_ENCODERS
    if not saw_encoder and (
        motor_at.size or (rows == "all" and np.isfinite(current["motor_pos_1"]))
    ):
        source = SOURCE_MOTOR_ENCODERS
        if rows == "encoder":
            at = motor_at
    t_rows = cols.t_ns[at]
    value_rows = np.column_stack([bus[c][at] for c in BUS_COLUMNS]) if len(cols) else []
    ref_t = cols.t_ns[is_ref]
    ref_ab = (
        np.column_stack(
            [cols.values_at(r, np.flatnonzero(is_ref)) for r in ("cmd_alpha", "cmd_beta")]
        )
        if is_ref.any()
        else np.zeros((0, 2))
    )
    bad_time = cols.bad_timestamps
    table = np.asarray(value_rows, dtype=float).reshape(len(t_rows), len(BUS_COLUMNS))
    cols = {"t_ns": np.asarray(t_rows, dtype=np.int64)}
    for i, name in enumerate(BUS_COLUMNS):
        cols[name] = table[:, i]
    l_r = tendon_from_motor_revolutions(cols["motor_cmd_1"] - motor_zero_rev[0], g)
    l_p = tendon_from_motor_revolutions(cols["motor_cmd_2"] - motor_zero_rev[1], g)
    cols["motor_cmd_alpha"], cols["motor_cmd_beta"] = joint_angles_from_tendons(
        l_r, l_p, g, strict=False
    )
    if not np.any(np.isfinite(cols["cmd_alpha"])):  # no reference frames on this bus
        cols["cmd_alpha"] = cols["motor_cmd_alpha"]
        cols["cmd_beta"] = cols["motor_cmd_beta"]
    cols["meas_alpha"], cols["meas_beta"] = joints_from_encoder_angles(
        cols["joint_1"], cols["joint_2"]
    )
    if source == SOURCE_MOTOR_ENCODERS:
        cols["meas_alpha"], cols["meas_beta"] = motor_joint_angles(
            cols["motor_pos_1"], cols["motor_pos_2"], g, motor_zero_rev
        )
    reference = None
    if len(ref_t) >= 2:
        last = np.append(np.diff(ref_t) > 0, True)  # of equal times the last frame counts
        if last.sum() >= 2:
            reference = {
                "t_ns": ref_t[last],
                "cmd_alpha": ref_ab[last, 0],
                "cmd_beta": ref_ab[last, 1],
            }
    log = WristLog({name: cols[name] for name in LOG_COLUMNS}, stats, reference)
    log.reordered, log.bad_timestamps = backwards, bad_time
    log.source = source
    return log


def motor_joint_angles(
    motor_pos_1_rev, motor_pos_2_rev, geometry: WristGeometry, motor_zero_rev=(0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """(alpha, beta) the two motor positions imply through the spool radius and the tendon
    map (rigid, inextensible tendons: what the motors alone can tell). NaN where unknown."""
    l_r = tendon_from_motor_revolutions(
        np.asarray(motor_pos_1_rev, float) - motor_zero_rev[0], geometry
    )
    l_p = tendon_from_motor_revolutions(
        np.asarray(motor_pos_2_rev, float) - motor_zero_rev[1], geometry
    )
    return joint_angles_from_tendons(l_r, l_p, geometry, strict=False)


def unwrap_finite(angle_rad: np.ndarray) -> np.ndarray:
    """np.unwrap over the finite samples only (NaN stays NaN), so angles interpolate."""
    a = np.asarray(angle_rad, dtype=float).copy()
    ok = np.isfinite(a)
    if ok.sum() > 1:
        a[ok] = np.unwrap(a[ok])
    return a


def reference_at(log: WristLog, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The commanded (alpha, beta) at ``t_ns``: interpolated between reference frames when the
    bus has them (NaN outside their span), else the held values of the encoder rows."""
    t = np.asarray(t_ns, dtype=np.int64)
    if log.reference is None:
        c = log.columns
        if not np.array_equal(t, c["t_ns"]):
            raise DataError("without reference frames the reference is known at encoder rows only")
        return c["cmd_alpha"], c["cmd_beta"]
    r = log.reference
    base = int(r["t_ns"][0])
    rx, tx = (r["t_ns"] - base).astype(float), (t - base).astype(float)
    alpha = np.interp(tx, rx, unwrap_finite(r["cmd_alpha"]))
    beta = np.interp(tx, rx, r["cmd_beta"])
    outside = (t < r["t_ns"][0]) | (t > r["t_ns"][-1])
    alpha[outside] = np.nan
    beta[outside] = np.nan
    return alpha, beta


def decode_wrist_log_file(path: str | Path, **kwargs) -> WristLog:
    """Any python-can log format (.blf, .asc, .csv, .log, .trc, ...) read by ``can.LogReader``."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"CAN log {p} does not exist")
    with can.LogReader(str(p)) as reader:
        return decode_wrist_log(reader, **kwargs)


def fingertip_tracking(log: WristLog, geometry: WristGeometry | None = None) -> dict[str, float]:
    """RMSE [mm] and R^2 of the measured fingertip (encoders) against the commanded one.

    The reference is interpolated at the encoder frames' times (see :func:`reference_at`).
    Rows before the first command or with a missing value are left out; positions are in
    the base frame (x, y, z), RMSE is of the Euclidean error, R^2 pooled over the axes.
    """
    c = log.columns
    cmd_alpha, cmd_beta = reference_at(log, c["t_ns"])
    ok = np.isfinite(cmd_alpha) & np.isfinite(cmd_beta)
    ok &= np.isfinite(c["meas_alpha"]) & np.isfinite(c["meas_beta"])
    if not np.any(ok):
        return {"samples": 0, "tracking_rmse_mm": float("nan"), "tracking_r2": float("nan")}
    ref = fingertip_position_m(cmd_alpha[ok], cmd_beta[ok], geometry)
    meas = fingertip_position_m(c["meas_alpha"][ok], c["meas_beta"][ok], geometry)
    return {
        "samples": int(ok.sum()),
        "tracking_rmse_mm": 1e3 * rmse_euclidean(ref, meas),
        "tracking_r2": r2(ref, meas),
    }


def row_angles(
    bus: dict[str, np.ndarray],
    geometry: WristGeometry,
    *,
    reference,
    source: str,
    motor_zero_rev: tuple[float, float] = (0.0, 0.0),
) -> dict[str, np.ndarray]:
    """The derived angles of rows of bus values (arrays, one entry per row), as
    :func:`decode_wrist_log` derives its columns: cmd_alpha / cmd_beta the reference where
    ``reference`` (Wrist_Reference frames on the bus by then; per row or one bool) or else
    the motor commands through the tendon map; meas_alpha / meas_beta from the joint
    encoders, or from the motors on an ODrive-only bus (``source``)."""
    l_r = tendon_from_motor_revolutions(bus["motor_cmd_1"] - motor_zero_rev[0], geometry)
    l_p = tendon_from_motor_revolutions(bus["motor_cmd_2"] - motor_zero_rev[1], geometry)
    motor_a, motor_b = joint_angles_from_tendons(l_r, l_p, geometry, strict=False)
    if source == SOURCE_MOTOR_ENCODERS:
        meas_a, meas_b = motor_joint_angles(
            bus["motor_pos_1"], bus["motor_pos_2"], geometry, motor_zero_rev
        )
    else:
        meas_a, meas_b = joints_from_encoder_angles(bus["joint_1"], bus["joint_2"])
    return {
        "motor_cmd_alpha": motor_a,
        "motor_cmd_beta": motor_b,
        "meas_alpha": meas_a,
        "meas_beta": meas_b,
        "cmd_alpha": np.where(reference, np.asarray(bus["cmd_alpha"], float), motor_a),
        "cmd_beta": np.where(reference, np.asarray(bus["cmd_beta"], float), motor_b),
    }


def fingertip_columns(signals: dict[str, float], geometry: WristGeometry) -> dict[str, float]:
    """The metrics table's fingertip columns (base frame, m) and their distance (mm), from
    the commanded and measured joint angles at a frame."""
    # both in one call (per frame, the call's overhead is what costs): the same numbers
    alpha = np.array([signals["cmd_alpha_rad"], signals["meas_alpha_rad"]], dtype=float)
    beta = np.array([signals["cmd_beta_rad"], signals["meas_beta_rad"]], dtype=float)
    cmd, meas = fingertip_position_m(alpha, beta, geometry)
    out = {}
    for k, axis in enumerate("xyz"):
        out[f"cmd_tip_{axis}_m"] = float(cmd[k])
        out[f"meas_tip_{axis}_m"] = float(meas[k])
    out["tracking_error_mm"] = float(1e3 * np.linalg.norm(cmd - meas))
    return out
