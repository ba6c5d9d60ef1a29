"""The rig file: one TOML description of a user's camera, CAN bus, wrist and cloth.

``kerchief rig init`` prints a commented template (the paper's rig), ``kerchief rig check``
validates one. ``record``, ``live`` and ``import`` take ``--rig FILE``: the session then
stores the resolved rig in ``rig/rig.json`` (the DBC copied beside it as ``rig/wrist.dbc``)
and its geometry and cloth in ``session.json``, so ``process``, ``batch``, ``info`` and the
exports decode and measure the session the same way on any machine, with no flag.

Unknown fields are refused and every error names its field (``wrist.d_m: ...``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from kerchief.capture.manifest import (
    REFERENCE_UNFOLDED_AREA_M2,
    HandkerchiefModel,
    SessionManifest,
    WristGeometryModel,
)
from kerchief.control.protocol import (
    DEFAULT_ENCODER_FRAME_ID,
    DEFAULT_MOTOR_NODES,
    DEFAULT_REFERENCE_FRAME_ID,
    ROLES,
    ProtocolConfig,
    WristProtocol,
)
from kerchief.errors import ConfigError
from kerchief.fileio.atomic import atomic_write_bytes, atomic_write_json
from kerchief.fileio.safe_io import confined, escaped, parse_json, parse_toml, read_input
from kerchief.types import WristGeometry

RIG_DIR = "rig"  # inside a session folder
RIG_JSON = "rig.json"
RIG_DBC = "wrist.dbc"
MAX_RIG_BYTES = 1 << 20
_DEFAULT_GEOMETRY = WristGeometry()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RigCamera(_Strict):
    model: str = "Intel RealSense D435"
    serial: str = ""  # empty: the first camera attached
    width: int = Field(default=640, gt=0, le=8192)
    height: int = Field(default=480, gt=0, le=8192)
    fps: float = Field(default=30.0, gt=0, le=1000, allow_inf_nan=False)
    depth_units_m: float = Field(default=0.001, gt=0, le=0.1, allow_inf_nan=False)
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
    motor_nodes: tuple[int, int] = DEFAULT_MOTOR_NODES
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
    beta_max_deg: float = Field(default=60.0, gt=0, lt=90, allow_inf_nan=False)
    tendon_travel_m: float = Field(default=0.020, gt=0, le=0.5, allow_inf_nan=False)
    motor_velocity_rev_s: float = Field(default=20.0, gt=0, le=1000, allow_inf_nan=False)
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
    unfolded_area_m2: float = Field(default=REFERENCE_UNFOLDED_AREA_M2, gt=0, le=25)


class RigSegmentation(_Strict):
    segmenter: Literal["classical", "sam2"] = "classical"
    prompt_box: str = ""  # "x0,y0,x1,y1" in colour pixels, empty for none
    prompt_points: list[str] = Field(default_factory=list)  # "x,y" on the cloth
    prompt_bg_points: list[str] = Field(default_factory=list)  # "x,y" not on the cloth


class Rig(_Strict):
    name: str = "kerchief reference rig (the paper's)"
    camera: RigCamera = Field(default_factory=RigCamera)
    can: RigCan = Field(default_factory=RigCan)
    wrist: RigWrist = Field(default_factory=RigWrist)
    handkerchief: RigHandkerchief = Field(default_factory=RigHandkerchief)
    segmentation: RigSegmentation = Field(default_factory=RigSegmentation)
    overrides: dict[str, Any] = Field(default_factory=dict)  # what flags changed, recorded

    def protocol_config(self, base_dir: Path | None) -> ProtocolConfig:
        """The CAN protocol: CANSimple on the rig's node ids, or its own DBC + signal map."""
        if not self.can.dbc and not self.can.signals:
            return ProtocolConfig.cansimple(
                self.can.motor_nodes, self.can.encoder_frame_id, self.can.reference_frame_id
            )
        if not (self.can.dbc and self.can.signals):
            raise ConfigError(
                "can.dbc and can.signals go together: an own DBC needs its signal map"
            )
        data = {
            "dbc": self.can.dbc,
            "signals": {r: s.model_dump() for r, s in self.can.signals.items()},
        }
        return ProtocolConfig.from_dict(data, base_dir=base_dir)


def _describe(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{loc}: {first['msg']}{more}"


def rig_from_dict(data: Any, origin: str) -> Rig:
    try:
        return Rig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{origin}: {_describe(err)}") from None


def _read(path: Path, kind: str) -> Any:
    """A rig's text through the bounded opener (regular file, size and nesting capped),
    parsed; one-line errors naming the file."""
    data = read_input(path, "rig file", MAX_RIG_BYTES)
    origin = f"rig file {escaped(str(path))}"
    return parse_toml(data, origin) if kind == "TOML" else parse_json(data, origin)


def load_rig(path: str | os.PathLike) -> tuple[Rig, Path]:
    """Read and validate a rig file (TOML); returns the rig and the folder its paths are
    relative to. Its protocol is built once here, so a bad DBC or signal map fails now."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(
            f"rig file {p} does not exist (make one with `kerchief rig init --out {p}`)"
        )
    rig = rig_from_dict(_read(p, "TOML"), str(p))
    check_storable(rig, str(p))
    WristProtocol(rig.protocol_config(p.parent))
    return rig, p.parent


def check_storable(rig: Rig, origin: str) -> None:
    """Refuse a rig that would make a session kerchief cannot open again: its manifest and
    ``rig/rig.json`` are checked against the reader's own size limits before any recording
    (a 600 000-character name passes the model, not the 1 MiB manifest bound)."""
    from kerchief.capture.manifest import MAX_MANIFEST_BYTES, default_camera

    manifest = apply_to_manifest(rig, SessionManifest(camera=default_camera()))
    size = len(manifest.model_dump_json(indent=2).encode())
    stored = len(json.dumps(rig.model_dump(), indent=2).encode())
    # half the bound: the rest of the manifest (twin settings, imports) needs room too
    if size > MAX_MANIFEST_BYTES // 2 or stored > MAX_RIG_BYTES:
        raise ConfigError(
            f"{escaped(origin)}: a session recorded with this rig would hold a {size}-byte "
            f"manifest and a {stored}-byte rig.json, more than a session may (name or fields "
            "far too long); shorten them"
        )


def with_overrides(rig: Rig, **fields: Any) -> Rig:
    """``rig`` with single fields replaced (``handkerchief.unfolded_area_m2=0.05``), each
    recorded in ``overrides``; None values are left alone."""
    data = rig.model_dump()
    done = dict(rig.overrides)
    for dotted, value in fields.items():
        if value is None:
            continue
        section, _, name = dotted.partition(".")
        if section not in data or not isinstance(data[section], dict) or name not in data[section]:
            raise ConfigError(f"no rig field {dotted!r}")
        data[section][name] = value
        done[dotted] = value
    data["overrides"] = done
    return rig_from_dict(data, "rig with overrides")


def apply_to_manifest(rig: Rig, manifest: SessionManifest) -> SessionManifest:
    """The manifest with the rig's wrist geometry, cloth and camera identity."""
    camera = manifest.camera.model_copy(
        update={"model": rig.camera.model, "serial": rig.camera.serial or manifest.camera.serial}
    )
    cloth = HandkerchiefModel(
        shape=rig.handkerchief.shape,
        tip_radius_m=rig.handkerchief.tip_radius_m,
        unfolded_area_m2=rig.handkerchief.unfolded_area_m2,
    )
    extra = {**manifest.extra, "rig": {"name": rig.name, "file": f"{RIG_DIR}/{RIG_JSON}"}}
    return manifest.model_copy(
        update={"camera": camera, "wrist": rig.wrist.geometry_model(), "handkerchief": cloth,
                "extra": extra}
    )  # fmt: skip


def store_rig(rig: Rig, base_dir: Path | None, session_dir: str | os.PathLike) -> Path:
    """Write the resolved rig into ``session_dir/rig/`` (its DBC copied in)."""
    folder = confined(session_dir, RIG_DIR)
    target = confined(session_dir, f"{RIG_DIR}/{RIG_JSON}")
    folder.mkdir(parents=True, exist_ok=True)
    data = rig.model_dump()
    if rig.can.dbc:
        source = Path(rig.can.dbc)
        if not source.is_absolute() and base_dir is not None:
            source = base_dir / source
        atomic_write_bytes(
            confined(session_dir, f"{RIG_DIR}/{RIG_DBC}"), read_input(source, "DBC file")
        )
        data["can"]["dbc"] = RIG_DBC
    parse_json(json.dumps(data), f"rig of {escaped(str(session_dir))}")  # the reader's bounds
    atomic_write_json(target, data)
    return target


def session_rig(session_dir: str | os.PathLike) -> Rig | None:
    """The rig a session was recorded with (None if it has none). Only files inside the
    session's ``rig/`` folder are read."""
    folder = confined(session_dir, RIG_DIR)
    path = confined(session_dir, f"{RIG_DIR}/{RIG_JSON}")
    if not (path.exists() or path.is_symlink()):
        return None
    rig = rig_from_dict(_read(path, "JSON"), str(path))
    if rig.can.dbc and Path(rig.can.dbc).name != rig.can.dbc:
        raise ConfigError(f"{path}: can.dbc must name a file inside {folder}, got {rig.can.dbc!r}")
    return rig


def session_protocol(session_dir: str | os.PathLike) -> WristProtocol | None:
    """The wrist protocol a session's CAN log is decoded with (None: kerchief's default)."""
    rig = session_rig(session_dir)
    if rig is None:
        return None
    if rig.can.dbc:
        confined(session_dir, f"{RIG_DIR}/{rig.can.dbc}")
    return WristProtocol(rig.protocol_config(Path(session_dir) / RIG_DIR))


def rig_summary(rig: Rig) -> dict[str, Any]:
    """What ``kerchief rig check`` prints: the resolved fields and the protocol's frames."""
    out = rig.model_dump()
    out["wrist"]["theta_rad"] = math.radians(rig.wrist.theta_deg)
    return out


def attach_rig(
    session_dir: str | os.PathLike, rig: Rig, base_dir: Path | None, *, keep_cloth: bool = False
) -> SessionManifest:
    """Store ``rig`` in a written session and put its geometry and cloth in the manifest.
    ``keep_cloth``: the session's own cloth stays (the twin's, whose area is exact)."""
    from kerchief.capture.manifest import read_manifest, write_manifest

    manifest = read_manifest(session_dir)
    updated = apply_to_manifest(rig, manifest)
    if keep_cloth:
        updated = updated.model_copy(update={"handkerchief": manifest.handkerchief})
    store_rig(rig, base_dir, session_dir)
    write_manifest(session_dir, updated)
    return updated
