"""The fields of a rig file, validated one by one (strict types, bounds, known roles).

:class:`RigFields` is what a rig file says; :class:`kerchief.capture.rig.Rig` is the
loaded rig built from it (protocol, limits, derived values).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator

from kerchief.capture.manifest import WristGeometryModel
from kerchief.control.limits import MAX_VEL_FF_REV_S
from kerchief.control.protocol import (
    DEFAULT_ENCODER_FRAME_ID,
    DEFAULT_MOTOR_NODES,
    DEFAULT_REFERENCE_FRAME_ID,
    ROLES,
)
from kerchief.errors import ConfigError
from kerchief.sim.params import SimParams
from kerchief.types import WristGeometry

_DEFAULT_GEOMETRY = WristGeometry()


class _Strict(BaseModel):
    # strict: a TOML string is not a number (``fps = "30"`` is refused), nor a bool an int
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RigCamera(_Strict):
    model: str = "Intel RealSense D435"
    serial: str = ""  # empty: the first camera attached
    # bounded as the twin takes them (a D435 streams at most 1920x1080, 90 fps colour)
    width: int = Field(default=640, ge=16, le=4096)
    height: int = Field(default=480, ge=16, le=4096)
    fps: float = Field(default=30.0, ge=1, le=240, allow_inf_nan=False)
    depth_units_m: float = Field(default=0.001, ge=1e-6, le=0.1, allow_inf_nan=False)
    exposure_us: float = Field(default=0.0, ge=0, le=1e6, allow_inf_nan=False)  # 0: auto


class SignalModel(_Strict):
    message: str
    signal: str
    frame_id: int | None = Field(default=None, ge=0, le=0x1FFFFFFF)
    scale: float = Field(default=1.0, allow_inf_nan=False)


class RigCan(_Strict):
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = Field(default=1_000_000, gt=0, le=10_000_000)
    dbc: str = ""  # empty: kerchief's wrist.dbc; a path is relative to the rig file
    # a TOML/JSON list of two ids (strict on the ids, not on list vs tuple)
    motor_nodes: tuple[StrictInt, StrictInt] = Field(default=DEFAULT_MOTOR_NODES, strict=False)
    encoder_frame_id: int = Field(default=DEFAULT_ENCODER_FRAME_ID, ge=0, le=0x7FF)
    reference_frame_id: int = Field(default=DEFAULT_REFERENCE_FRAME_ID, ge=0, le=0x7FF)
    signals: dict[str, SignalModel] = Field(default_factory=dict)  # role -> signal (own DBC)

    @field_validator("signals")
    @classmethod
    def _known_roles(cls, v: dict[str, SignalModel]) -> dict[str, SignalModel]:
        unknown = sorted(set(v) - set(ROLES))
        if unknown:
            raise ValueError(f"unknown role {unknown[0]!r}; roles are {', '.join(ROLES)}")
        return v


class RigWrist(_Strict):
    d_m: float = Field(default=_DEFAULT_GEOMETRY.d_m, gt=0, le=1, allow_inf_nan=False)
    w_m: float = Field(default=_DEFAULT_GEOMETRY.w_m, gt=0, le=1, allow_inf_nan=False)
    theta_deg: float = Field(default=45.0, ge=-180, le=180, allow_inf_nan=False)
    spool_radius_m: float = Field(default=_DEFAULT_GEOMETRY.spool_radius_m, gt=0, le=1)
    fingertip_offset_m: float = Field(default=_DEFAULT_GEOMETRY.fingertip_offset_m, ge=0, le=2)
    # the controller's limits (control/limits.py checks them again, with the geometry)
    beta_max_deg: float = Field(default=60.0, gt=0, lt=90, allow_inf_nan=False)
    tendon_travel_m: float = Field(default=0.020, gt=0, le=0.5, allow_inf_nan=False)
    motor_velocity_rev_s: float = Field(default=20.0, gt=0, le=MAX_VEL_FF_REV_S)
    motor_accel_rev_s2: float = Field(default=1000.0, gt=0, le=1e5, allow_inf_nan=False)
    controller_hz: float = Field(default=500.0, ge=1, le=10_000, allow_inf_nan=False)

    def geometry_model(self) -> WristGeometryModel:
        return WristGeometryModel(
            d_m=self.d_m, w_m=self.w_m, theta_rad=math.radians(self.theta_deg),
            spool_radius_m=self.spool_radius_m, fingertip_offset_m=self.fingertip_offset_m,
        )  # fmt: skip


class RigHandkerchief(_Strict):
    shape: str = "octagonal_star"
    tip_radius_m: float = Field(default=0.275, gt=0, le=5, allow_inf_nan=False)
    # None: the star's own area for tip_radius_m (the particle model's octagon); a measured
    # value (`rig measure-cloth`) replaces it
    unfolded_area_m2: float | None = Field(default=None, gt=0, le=25, allow_inf_nan=False)


class RigSegmentation(_Strict):
    segmenter: Literal["classical", "sam2"] = "classical"
    prompt_box: str = ""  # "x0,y0,x1,y1" in colour pixels, empty for none
    prompt_points: list[str] = Field(default_factory=list)  # "x,y" on the cloth
    prompt_bg_points: list[str] = Field(default_factory=list)  # "x,y" not on the cloth


class RigFields(_Strict):
    """What a rig file says, validated field by field (:class:`Rig` is the loaded rig)."""

    name: str = "kerchief reference rig (the paper's)"
    camera: RigCamera = Field(default_factory=RigCamera)
    can: RigCan = Field(default_factory=RigCan)
    wrist: RigWrist = Field(default_factory=RigWrist)
    handkerchief: RigHandkerchief = Field(default_factory=RigHandkerchief)
    segmentation: RigSegmentation = Field(default_factory=RigSegmentation)
    overrides: dict[str, Any] = Field(default_factory=dict)  # what flags changed, recorded


def star_area_m2(tip_radius_m: float) -> float:
    """The unfolded area of the particle model's star of this tip radius."""
    return SimParams(tip_radius_m=tip_radius_m).unfolded_area_m2


def _describe(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{loc}: {first['msg']}{more}"


def fields_from_dict(data: Any, origin: str) -> RigFields:
    try:
        return RigFields.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{origin}: {_describe(err)}") from None
