"""Core value types shared by every layer. Timestamps are integer nanoseconds."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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

    def as_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Frame:
    """One RGB-D frame. ``depth`` is uint16 (times ``depth_scale``) or float32 metres."""

    index: int
    t_ns: int
    color: np.ndarray
    depth: np.ndarray
    device_t_ns: int | None = None
    flags: tuple[str, ...] = ()


@dataclass
class FrameMetrics:
    """What the measurement stage computes for one frame."""

    t_ns: int
    mask_px: int
    median_depth_m: float
    area_m2: float
    unfolding: float
    valid_depth_fraction: float = float("nan")
    flags: tuple[str, ...] = field(default_factory=tuple)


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
