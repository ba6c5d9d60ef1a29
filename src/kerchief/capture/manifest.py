"""The session manifest, ``session.json``: what was recorded, with which camera and wrist.

Validated on read (pydantic v2, unknown fields refused) so a typo in a hand-edited
manifest becomes one clear :class:`~kerchief.errors.ConfigError` naming the field and file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from kerchief.errors import ConfigError, SessionError
from kerchief.fileio.atomic import atomic_write_text
from kerchief.types import Intrinsics, WristGeometry

SCHEMA_VERSION = 1
MANIFEST_NAME = "session.json"
# Bounds that keep a hostile manifest from sizing allocations or divisions: a real
# session.json is a few kB, images are at most 8K, a camera delivers >= 0.1 frame/s.
MAX_MANIFEST_BYTES = 1 << 20
MAX_JSON_DEPTH = 32
MAX_IMAGE_SIDE = 8192
MIN_FPS = 0.1

# The reference scene of DESIGN.md: octagon through the 8 sector centroids, 2*sqrt(2)*r_c^2.
REFERENCE_CENTROID_RADIUS_M = 0.1565
REFERENCE_UNFOLDED_AREA_M2 = 2.0 * math.sqrt(2.0) * REFERENCE_CENTROID_RADIUS_M**2


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class IntrinsicsModel(_Strict):
    width: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    height: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    fx: float = Field(gt=0, le=1e7, allow_inf_nan=False)
    fy: float = Field(gt=0, le=1e7, allow_inf_nan=False)
    cx: float = Field(ge=-1e7, le=1e7, allow_inf_nan=False)
    cy: float = Field(ge=-1e7, le=1e7, allow_inf_nan=False)

    def to_intrinsics(self, depth_scale: float) -> Intrinsics:
        return Intrinsics(
            self.width, self.height, self.fx, self.fy, self.cx, self.cy, depth_scale=depth_scale
        )

    @classmethod
    def from_intrinsics(cls, k: Intrinsics) -> IntrinsicsModel:
        return cls(width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy)


class ExtrinsicsModel(_Strict):
    """Rigid transform from the depth camera frame to the color camera frame."""

    rotation: list[list[float]] = Field(
        default_factory=lambda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    )
    translation_m: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    @field_validator("rotation")
    @classmethod
    def _rotation_3x3(cls, v: list[list[float]]) -> list[list[float]]:
        if len(v) != 3 or any(len(row) != 3 for row in v):
            raise ValueError("rotation must be a 3x3 matrix")
        return v

    @field_validator("translation_m")
    @classmethod
    def _translation_3(cls, v: list[float]) -> list[float]:
        if len(v) != 3:
            raise ValueError("translation_m must have 3 entries")
        return v


class CameraModel(_Strict):
    model: str = "unknown"
    serial: str = ""
    fps: float = Field(ge=MIN_FPS, le=1000, allow_inf_nan=False)
    color: IntrinsicsModel
    depth: IntrinsicsModel
    depth_scale_m: float = Field(default=0.001, gt=1e-9, le=1.0, allow_inf_nan=False)
    depth_to_color: ExtrinsicsModel = Field(default_factory=ExtrinsicsModel)
    # True: stored depth already lies in the colour camera's pixel grid (a folder of
    # pre-aligned frames) and is never registered again; False: depth as the depth sensor
    # gave it, registered with `depth_to_color` when measured.
    depth_registered: bool = False
    color_format: Literal["jpg", "png"] = "jpg"
    # Minimum delay from exposure to host arrival, if calibrated (0: unknown). Timestamps
    # alone cannot reveal it; the pipeline subtracts it from the fitted frame times.
    latency_ms: float = Field(default=0.0, ge=0, le=1000, allow_inf_nan=False)

    def color_intrinsics(self) -> Intrinsics:
        return self.color.to_intrinsics(self.depth_scale_m)

    def depth_intrinsics(self) -> Intrinsics:
        return self.depth.to_intrinsics(self.depth_scale_m)


class WristGeometryModel(_Strict):
    d_m: float = Field(default=WristGeometry.d_m, gt=0, allow_inf_nan=False)
    w_m: float = Field(default=WristGeometry.w_m, gt=0, allow_inf_nan=False)
    theta_rad: float = Field(default=WristGeometry.theta_rad, allow_inf_nan=False)
    spool_radius_m: float = Field(default=WristGeometry.spool_radius_m, gt=0, allow_inf_nan=False)
    fingertip_offset_m: float = Field(
        default=WristGeometry.fingertip_offset_m, ge=0, allow_inf_nan=False
    )

    def to_geometry(self) -> WristGeometry:
        return WristGeometry(**self.model_dump())


class HandkerchiefModel(_Strict):
    shape: str = "octagonal_star"
    tip_radius_m: float = Field(default=0.275, gt=0, allow_inf_nan=False)
    unfolded_area_m2: float = Field(default=REFERENCE_UNFOLDED_AREA_M2, gt=0, allow_inf_nan=False)


class StrategyModel(_Strict):
    name: str = "accel"
    params: dict[str, float] = Field(default_factory=dict)


class ClockModel(_Strict):
    """Which clocks the timestamps come from; ``host_t_ns`` in frames.csv is the session clock."""

    host_clock: str = "time.time_ns at frame arrival"
    camera_clock: str = "device hardware clock"
    can_clock: str = "host clock at message reception"
    notes: str = ""


class SessionManifest(_Strict):
    schema_version: Literal[1] = SCHEMA_VERSION
    created_ns: int = 0
    source: str = "unknown"
    camera: CameraModel
    wrist: WristGeometryModel = Field(default_factory=WristGeometryModel)
    handkerchief: HandkerchiefModel = Field(default_factory=HandkerchiefModel)
    strategy: StrategyModel = Field(default_factory=StrategyModel)
    clock: ClockModel = Field(default_factory=ClockModel)
    extra: dict[str, Any] = Field(default_factory=dict)


def default_camera(
    width: int = 640, height: int = 480, fps: float = 30.0, hfov_deg: float = 69.0, **kw: Any
) -> CameraModel:
    """A RealSense-D435-like pinhole camera (same intrinsics for color and depth)."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    k = IntrinsicsModel(
        width=width, height=height, fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0
    )
    return CameraModel(fps=fps, color=k, depth=k, **kw)


def _describe(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        parts.append(f"{loc}: {e['msg']}")
    return "; ".join(parts)


def _depth(obj: Any) -> int:
    """Nesting depth of decoded JSON, iteratively (no recursion to exhaust)."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        item, d = stack.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, d)
            if d <= MAX_JSON_DEPTH:
                stack.extend(
                    (v, d + 1) for v in (item.values() if isinstance(item, dict) else item)
                )
    return deepest


def manifest_from_dict(data: Any, origin: str = "manifest") -> SessionManifest:
    if _depth(data) > MAX_JSON_DEPTH:
        raise ConfigError(f"{origin}: session manifest nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        return SessionManifest.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{origin}: invalid session manifest: {_describe(err)}") from None


def read_manifest(path: str | os.PathLike) -> SessionManifest:
    """Read and validate ``session.json`` (``path`` may be the file or the session folder).

    The read is bounded (a regular file of at most 1 MiB: a link to /dev/zero is refused),
    and so is the JSON's nesting.
    """
    from kerchief.fileio.safe_io import read_bounded

    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_NAME
    if not path.exists():
        raise SessionError(f"{path}: no session manifest (is this a session folder?)")
    try:
        raw = read_bounded(path, MAX_MANIFEST_BYTES, "session manifest")
    except (OSError, ValueError) as err:
        raise SessionError(f"{path}: cannot read the session manifest: {err}") from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: session manifest is not valid JSON: {err}") from None
    except RecursionError:
        raise ConfigError(
            f"{path}: session manifest nested deeper than {MAX_JSON_DEPTH} levels"
        ) from None
    return manifest_from_dict(data, origin=str(path))


def write_manifest(path: str | os.PathLike, manifest: SessionManifest) -> Path:
    """Write the manifest atomically (``path`` may be the file or the session folder).

    What is written is first checked with the reader's own rules (size, nesting, the model),
    so a session is never written that :func:`read_manifest` refuses."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_NAME
    text = manifest.model_dump_json(indent=2) + "\n"
    size = len(text.encode("utf-8"))
    if size > MAX_MANIFEST_BYTES:
        raise ConfigError(
            f"{path}: the session manifest would be {size} bytes, more than the "
            f"{MAX_MANIFEST_BYTES} a reader accepts (a name or note far too long); not written"
        )
    try:
        again = json.loads(text)
    except RecursionError:
        raise ConfigError(
            f"{path}: the session manifest would nest too deep; not written"
        ) from None
    manifest_from_dict(again, origin=f"{path} (before writing)")
    return atomic_write_text(path, text)
