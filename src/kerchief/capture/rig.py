"""The rig file: one TOML description of a user's camera, CAN bus, wrist and cloth.

``kerchief rig init`` prints a commented template (the paper's rig), ``kerchief rig check``
validates one. ``record``, ``live`` and ``import`` take ``--rig FILE``: the session then
stores the resolved rig in ``rig/rig.json`` (the DBC copied beside it as ``rig/wrist.dbc``)
and its geometry and cloth in ``session.json``, so ``process``, ``batch``, ``info`` and the
exports decode and measure the session the same way on any machine, with no flag.

One run loads a rig once (:meth:`Rig.load`, :meth:`Rig.of_session`): the DBC is parsed
then, the limits and control rate checked as the controller checks them. Unknown fields
and wrong types (``fps = "30"``) are refused, and every error names the file and the field
(``my_rig.toml: wrist.d_m: ...``).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

from kerchief.capture.manifest import HandkerchiefModel, SessionManifest
from kerchief.capture.rig_fields import (
    RigCamera,
    RigCan,
    RigFields,
    RigHandkerchief,
    RigSegmentation,
    RigWrist,
    fields_from_dict,
    star_area_m2,
)
from kerchief.control.limits import WristLimits
from kerchief.control.motor_loop import ControllerConfig
from kerchief.control.protocol import ProtocolConfig, WristProtocol
from kerchief.errors import ConfigError
from kerchief.fileio.atomic import atomic_write_bytes, atomic_write_json
from kerchief.fileio.safe_io import confined, escaped, parse_json, parse_toml, read_input
from kerchief.sim.params import SimParams
from kerchief.types import WristGeometry

RIG_DIR = "rig"  # inside a session folder
RIG_JSON = "rig.json"
RIG_DBC = "wrist.dbc"
MAX_RIG_BYTES = 1 << 20


def _protocol_field(message: str) -> str:
    """The rig field a protocol error is about."""
    if message.startswith("DBC file"):
        return "can.dbc"
    match = re.search(r"role '([a-z_0-9]+)'", message)
    return f"can.signals.{match.group(1)}" if match else "can.signals"


def _limit_field(message: str) -> str:
    """The rig field a limit error is about (WristLimits names it first: ``limit NAME``)."""
    match = re.match(r"limit ([a-z_0-9]+)", message)
    return f"wrist.{match.group(1)}" if match else "wrist"


class Rig:
    """A loaded rig: its fields, the folder its paths are relative to, and what is built
    from them once — the CAN protocol (the DBC parsed here, once per run), the wrist
    geometry, the controller's limits and rate, the cloth's unfolded area. Building it runs
    every check the twin and the controller run, so a rig that loads is one they accept;
    each error names the file (``origin``) and the field."""

    def __init__(
        self,
        fields: RigFields | None = None,
        base_dir: Path | None = None,
        origin: str = "the default rig",
    ) -> None:
        self.fields = fields or RigFields()
        self.base_dir = base_dir
        self.origin = origin
        f = self.fields
        try:
            self._protocol_config = self._build_protocol_config()
            self._protocol = WristProtocol(self._protocol_config)
        except ConfigError as exc:
            raise ConfigError(f"{origin}: {_protocol_field(str(exc))}: {exc}") from None
        self._geometry = f.wrist.geometry_model().to_geometry()
        w = f.wrist
        try:
            self._limits = WristLimits(
                w.beta_max_deg, w.tendon_travel_m, w.motor_velocity_rev_s, w.motor_accel_rev_s2
            )
            self._limits.check_against(self._geometry)
        except ConfigError as exc:
            raise ConfigError(f"{origin}: {_limit_field(str(exc))}: {exc}") from None
        self._controller = ControllerConfig(rate_hz=w.controller_hz)
        area = f.handkerchief.unfolded_area_m2
        self._area_m2 = star_area_m2(f.handkerchief.tip_radius_m) if area is None else area

    # -- loading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Rig:
        """Read and validate a rig file (TOML)."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(
                f"rig file {p} does not exist (make one with `kerchief rig init --out {p}`)"
            )
        rig = cls(fields_from_dict(_read(p, "TOML"), str(p)), p.parent, str(p))
        rig.check_storable()
        return rig

    @classmethod
    def of_session(cls, session_dir: str | os.PathLike) -> Rig | None:
        """The rig a session was recorded with (None if it has none). Only files inside the
        session's ``rig/`` folder are read."""
        folder = confined(session_dir, RIG_DIR)
        path = confined(session_dir, f"{RIG_DIR}/{RIG_JSON}")
        if not (path.exists() or path.is_symlink()):
            return None
        fields = fields_from_dict(_read(path, "JSON"), str(path))
        if fields.can.dbc and Path(fields.can.dbc).name != fields.can.dbc:
            raise ConfigError(
                f"{path}: can.dbc must name a file inside {folder}, got {fields.can.dbc!r}"
            )
        if fields.can.dbc:
            confined(session_dir, f"{RIG_DIR}/{fields.can.dbc}")
        return cls(fields, Path(session_dir) / RIG_DIR, str(path))

    def check_storable(self) -> None:
        """Refuse a rig that would make a session kerchief cannot open again: its manifest
        and ``rig/rig.json`` are checked against the reader's own size limits before any
        recording (a 600 000-character name passes the model, not the 1 MiB manifest bound)."""
        from kerchief.capture.manifest import MAX_MANIFEST_BYTES, default_camera

        manifest = self.apply_to_manifest(SessionManifest(camera=default_camera()))
        size = len(manifest.model_dump_json(indent=2).encode())
        stored = len(json.dumps(self.resolved(), indent=2).encode())
        # half the bound: the rest of the manifest (twin settings, imports) needs room too
        if size > MAX_MANIFEST_BYTES // 2 or stored > MAX_RIG_BYTES:
            raise ConfigError(
                f"{escaped(self.origin)}: a session recorded with this rig would hold a "
                f"{size}-byte manifest and a {stored}-byte rig.json, more than a session may "
                "(name or fields far too long); shorten them"
            )

    def with_overrides(self, **dotted: Any) -> Rig:
        """This rig with single fields replaced (``handkerchief.unfolded_area_m2=0.05``),
        each recorded in ``overrides``; None values are left alone."""
        data = self.fields.model_dump()
        done = dict(self.fields.overrides)
        for name, value in dotted.items():
            if value is None:
                continue
            section, _, field = name.partition(".")
            if (
                section not in data
                or not isinstance(data[section], dict)
                or field not in data[section]
            ):
                raise ConfigError(f"no rig field {name!r}")
            data[section][field] = value
            done[name] = value
        data["overrides"] = done
        return Rig(fields_from_dict(data, f"{self.origin} with overrides"), self.base_dir,
                   f"{self.origin} with overrides")  # fmt: skip

    # -- the fields ----------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.fields.name

    @property
    def camera(self) -> RigCamera:
        return self.fields.camera

    @property
    def can(self) -> RigCan:
        return self.fields.can

    @property
    def wrist(self) -> RigWrist:
        return self.fields.wrist

    @property
    def handkerchief(self) -> RigHandkerchief:
        return self.fields.handkerchief

    @property
    def segmentation(self) -> RigSegmentation:
        return self.fields.segmentation

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Rig) and other.fields == self.fields

    __hash__ = None  # type: ignore[assignment]

    # -- what is built from them ---------------------------------------------------------------
    def protocol(self) -> WristProtocol:
        """The CAN protocol: CANSimple on the rig's node ids, or its own DBC + signal map."""
        return self._protocol

    def geometry(self) -> WristGeometry:
        return self._geometry

    def limits(self) -> WristLimits:
        """The controller's four command limits (bend, tendon travel, motor speed, accel)."""
        return self._limits

    def controller_config(self) -> ControllerConfig:
        """The controller's settings: the rig's control rate, kerchief's gains."""
        return self._controller

    def unfolded_area_m2(self) -> float:
        """The cloth's unfolded area: the rig's measured value, else the star's own."""
        return self._area_m2

    def sim_params(self) -> SimParams:
        """The cloth model of the rig's handkerchief (its tip radius)."""
        return SimParams(tip_radius_m=self.fields.handkerchief.tip_radius_m)

    def bus_spec(self) -> str:
        """``interface:channel``, the default of ``--can`` with a real camera."""
        return f"{self.can.interface}:{self.can.channel}"

    def bus_options(self) -> dict[str, Any]:
        """Keywords for python-can's ``Bus``: the rig's bitrate (interfaces that set their
        bitrate in the OS, like socketcan, ignore it)."""
        return {"bitrate": self.can.bitrate}

    def _build_protocol_config(self) -> ProtocolConfig:
        can = self.fields.can
        if not can.dbc and not can.signals:
            return ProtocolConfig.cansimple(
                can.motor_nodes, can.encoder_frame_id, can.reference_frame_id
            )
        if not (can.dbc and can.signals):
            raise ConfigError(
                "can.dbc and can.signals go together: an own DBC needs its signal map"
            )
        data = {"dbc": can.dbc, "signals": {r: s.model_dump() for r, s in can.signals.items()}}
        return ProtocolConfig.from_dict(data, base_dir=self.base_dir)

    def dbc_path(self) -> Path | None:
        """The rig's own DBC file (None: kerchief's)."""
        return (
            None if self._protocol_config.dbc_path is None else Path(self._protocol_config.dbc_path)
        )

    # -- sessions ------------------------------------------------------------------------------
    def resolved(self) -> dict[str, Any]:
        """The fields as stored in a session: derived values filled in (computed once)."""
        data = self.fields.model_dump()
        data["handkerchief"]["unfolded_area_m2"] = self._area_m2
        return data

    def apply_to_manifest(self, manifest: SessionManifest) -> SessionManifest:
        """The manifest with the rig's wrist geometry, cloth and camera identity."""
        camera = manifest.camera.model_copy(update={
            "model": self.camera.model, "serial": self.camera.serial or manifest.camera.serial,
        })  # fmt: skip
        cloth = HandkerchiefModel(
            shape=self.handkerchief.shape,
            tip_radius_m=self.handkerchief.tip_radius_m,
            unfolded_area_m2=self._area_m2,
        )
        extra = {**manifest.extra, "rig": {"name": self.name, "file": f"{RIG_DIR}/{RIG_JSON}"}}
        return manifest.model_copy(
            update={"camera": camera, "wrist": self.wrist.geometry_model(), "handkerchief": cloth,
                    "extra": extra}
        )  # fmt: skip

    def store(self, session_dir: str | os.PathLike) -> Path:
        """Write the resolved rig into ``session_dir/rig/`` (its DBC copied in)."""
        folder = confined(session_dir, RIG_DIR)
        target = confined(session_dir, f"{RIG_DIR}/{RIG_JSON}")
        folder.mkdir(parents=True, exist_ok=True)
        data = self.resolved()
        dbc = self.dbc_path()
        if dbc is not None:
            atomic_write_bytes(
                confined(session_dir, f"{RIG_DIR}/{RIG_DBC}"), read_input(dbc, "DBC file")
            )
            data["can"]["dbc"] = RIG_DBC
        parse_json(json.dumps(data), f"rig of {escaped(str(session_dir))}")  # the reader's bounds
        atomic_write_json(target, data)
        return target

    def attach(
        self, session_dir: str | os.PathLike, *, keep_shape: bool = False
    ) -> SessionManifest:
        """Store the rig in a written session and put its geometry and cloth in the manifest.
        ``keep_shape``: the session's own cloth description stays (the twin's, whose area
        is the rig's, see :meth:`check_twin`)."""
        from kerchief.capture.manifest import read_manifest, write_manifest

        manifest = read_manifest(session_dir)
        updated = self.apply_to_manifest(manifest)
        if keep_shape:
            updated = updated.model_copy(update={"handkerchief": manifest.handkerchief})
        self.store(session_dir)
        write_manifest(session_dir, updated)
        return updated

    def check_twin(self, params: SimParams) -> None:
        """The synthetic twin renders the star of the rig's tip radius: a cloth other than
        that (another tip radius, or an unfolded area other than the star's) cannot be
        honoured, nor a fixed exposure; each is refused, naming its field."""
        tip = self.handkerchief.tip_radius_m
        if not math.isclose(params.tip_radius_m, tip, rel_tol=1e-12):
            raise ConfigError(
                f"--sim-param tip_radius_m={params.tip_radius_m:g} contradicts {self.origin}: "
                f"handkerchief.tip_radius_m = {tip:g}; set it in the rig file"
            )
        given, twin_area_m2 = self.fields.handkerchief.unfolded_area_m2, params.unfolded_area_m2
        if given is not None and not math.isclose(given, twin_area_m2, rel_tol=1e-9):
            where = (
                "--unfolded-area-m2" if "handkerchief.unfolded_area_m2" in self.fields.overrides
                else f"{self.origin}: handkerchief.unfolded_area_m2"
            )  # fmt: skip
            raise ConfigError(
                f"{where} = {given:g} m^2, but the twin's cloth of tip radius {tip:g} m has "
                f"{twin_area_m2:.5f} m^2: with --camera sim set handkerchief.tip_radius_m "
                "instead and leave the area out"
            )
        if self.camera.exposure_us:
            raise ConfigError(
                f"{self.origin}: camera.exposure_us: the twin has no exposure model; "
                "set it to 0 (auto) with --camera sim"
            )

    def camera_options(self) -> dict[str, Any]:
        """Keywords for a live :class:`~kerchief.sources.realsense.RealSenseSource`: which
        camera, its stream size and rate, depth units and exposure (None: auto)."""
        c = self.camera
        return {
            "serial": c.serial or None, "width": c.width, "height": c.height,
            "fps": round(c.fps), "depth_units_m": c.depth_units_m,
            "exposure_us": c.exposure_us or None,
        }  # fmt: skip


def _read(path: Path, kind: str) -> Any:
    """A rig's text through the bounded opener (regular file, size and nesting capped),
    parsed; one-line errors naming the file."""
    data = read_input(path, "rig file", MAX_RIG_BYTES)
    origin = f"rig file {escaped(str(path))}"
    return parse_toml(data, origin) if kind == "TOML" else parse_json(data, origin)


def session_protocol(session_dir: str | os.PathLike) -> WristProtocol | None:
    """The wrist protocol a session's CAN log is decoded with (None: kerchief's default)."""
    rig = Rig.of_session(session_dir)
    return None if rig is None else rig.protocol()


def rig_summary(rig: Rig) -> dict[str, Any]:
    """What ``kerchief rig check`` prints: the resolved fields and the protocol's frames."""
    out = rig.resolved()
    out["wrist"]["theta_rad"] = math.radians(rig.wrist.theta_deg)
    return out
