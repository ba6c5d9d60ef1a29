"""Core value types shared by every layer. Timestamps are integer nanoseconds.

Also what flows from the measuring stage into its sinks: one :class:`FrameRecord` per
camera frame, the metrics table schema (``METRICS_COLUMNS``) and the :class:`Sink` protocol
(``open`` once with the session context, ``write`` per record, ``close`` at the end, also
after an error, so files are finished or removed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

# Columns of a decoded wrist log (a DataFrame or dict of equal-length arrays).
# Angles in radians, motor positions in motor revolutions.
WRIST_LOG_COLUMNS: tuple[str, ...] = (
    "t_ns",
    "cmd_alpha",
    "cmd_beta",
    "motor_cmd_1",
    "motor_cmd_2",
    "joint_1",
    "joint_2",
)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one stream, in pixels; ``depth_scale`` is metres per depth unit."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 0.001

    def __post_init__(self) -> None:
        from kerchief.errors import ConfigError

        if self.width <= 0 or self.height <= 0:
            raise ConfigError(
                f"intrinsics width/height must be positive, got {self.width}x{self.height}"
            )
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"intrinsics {name} must be a positive finite number, got {value}"
                )
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ConfigError(f"depth_scale must be positive, got {self.depth_scale}")


@dataclass
class Frame:
    """One RGB-D frame. ``depth`` is uint16 (times ``depth_scale``) or float32 metres."""

    index: int
    t_ns: int
    color: np.ndarray
    depth: np.ndarray
    device_t_ns: int | None = None
    flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class WristGeometry:
    """Wrist dimensions (DESIGN.md, "Wrist defaults"); a session manifest overrides them.

    ``d_m`` is the distance between the two rolling-circle centres (the paper's D),
    ``w_m`` the tendon tunnel width, ``theta_rad`` the tendon tunnel angle on the base,
    ``spool_radius_m`` the motor spool radius and ``fingertip_offset_m`` the fingertip's
    distance beyond the end frame along its z axis.
    """

    d_m: float = 0.063
    w_m: float = 0.035
    theta_rad: float = math.pi / 4
    spool_radius_m: float = 0.010
    fingertip_offset_m: float = 0.150

    def __post_init__(self) -> None:
        from kerchief.errors import ConfigError

        for name in ("d_m", "w_m", "spool_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"wrist geometry {name} must be positive and finite, got {value}")
        if not (math.isfinite(self.fingertip_offset_m) and self.fingertip_offset_m >= 0):
            raise ConfigError(
                f"wrist geometry fingertip_offset_m must be >= 0, got {self.fingertip_offset_m}"
            )
        if not math.isfinite(self.theta_rad):
            raise ConfigError(f"wrist geometry theta_rad must be finite, got {self.theta_rad}")


# Columns of derived/metrics.parquet, in order. Angles in rad, positions in m, motor
# positions in motor revolutions; NaN where a signal is missing at that frame.
METRICS_COLUMNS: tuple[str, ...] = (
    "frame_index",  # int64, the session's frame index
    "t_ns",  # int64, host clock
    "t_s",  # float64, seconds since the first frame
    "device_t_ns",  # int64, camera clock (-1 when unknown)
    "mask_px",  # int64
    "median_depth_m",
    "area_m2",  # the paper's form: N_px (Z/fx)(Z/fy), Z the median valid depth
    "area_m2_per_pixel",  # sum Z_i^2 / (fx fy) over valid mask pixels
    "unfolding",  # area_m2 / the manifest's fully unfolded area
    "valid_depth_fraction",
    "flags",  # str, ";"-joined (empty when the frame is clean)
    "seg_confidence",  # the segmenter's confidence in this frame's mask, 0..1
    "seg_flags",  # str, ";"-joined track events (empty, area_jump, border, reinit, ...)
    "cmd_alpha_rad",
    "cmd_beta_rad",
    "meas_alpha_rad",  # from the joint encoders
    "meas_beta_rad",
    "joint_1_rad",  # raw decoupled subchain encoder angles
    "joint_2_rad",
    "motor_cmd_1_rev",
    "motor_cmd_2_rev",
    "motor_pos_1_rev",  # from Get_Encoder_Estimates
    "motor_pos_2_rev",
    "motor_vel_1_rev_s",
    "motor_vel_2_rev_s",
    "cmd_tip_x_m",
    "cmd_tip_y_m",
    "cmd_tip_z_m",
    "meas_tip_x_m",
    "meas_tip_y_m",
    "meas_tip_z_m",
    "tracking_error_mm",
    "sim_unfolding",  # the simulator's prediction on the same commands, at frame time
)


@dataclass
class FrameRecord:
    """Everything known about one frame after measurement. ``values`` holds METRICS_COLUMNS."""

    frame: Frame
    values: dict[str, Any]
    mask: np.ndarray | None = None  # bool HxW
    sim_positions_m: np.ndarray | None = None  # (8, 3) simulated particles at this frame
    contact_m: np.ndarray | None = None  # (3,) simulated contact point
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def unfolding(self) -> float:
        return float(self.values.get("unfolding", float("nan")))


@dataclass
class SessionContext:
    """What a sink needs once: the session folder, its manifest and camera calibration."""

    session_dir: str
    manifest: Any  # kerchief.capture.manifest.SessionManifest
    fps: float
    extras: dict[str, Any] = field(default_factory=dict)


class Sink(Protocol):
    def open(self, context: SessionContext) -> None: ...

    def write(self, record: FrameRecord) -> None: ...

    def close(self) -> None: ...
