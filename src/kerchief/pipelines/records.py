"""What flows from the pipeline's measuring stage into its sinks, and the metrics table schema.

One :class:`FrameRecord` per camera frame. Sinks (metrics table, masks, Rerun, datasets)
implement :class:`Sink`: ``open`` once with the session context, ``write`` per record,
``close`` at the end (also after an error, so files are finished or removed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from kerchief.types import Frame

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
