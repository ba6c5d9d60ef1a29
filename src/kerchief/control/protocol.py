"""The wrist's CAN protocol: a DBC file plus a mapping from log roles to DBC signals.

The default is ``wrist.dbc`` in this package: ODrive CANSimple for the two motors (bus id
= node_id << 5 | command; Set_Input_Pos 0x0C, Get_Encoder_Estimates 0x09, Heartbeat 0x01,
Set_Axis_State 0x07, all 8 bytes as in ODrive's own ``odrive-cansimple.dbc``) and
kerchief's own joint-encoder frame ``Joint_Encoders`` (0x310, 8 bytes: two int24 angles in
micro-radians, a sequence counter and a status byte).

Short frames: a frame shorter than its DBC length decodes (zero-padded) only when every
signal of its message lies inside the bytes it has, e.g. the 4-byte ``Set_Axis_State``
some CANSimple clients send (the ODrive reads only its first 4 bytes). Any other length
is a wrong-length frame.

A wrist with other motors keeps the code: write a DBC and a :class:`ProtocolConfig`
(``ProtocolConfig.from_dict``; a rig file's ``can.dbc`` and ``can.signals``) saying, for each *role* below, which
message and signal carry it, on which bus id, and the scale to kerchief's units
(motor positions in revolutions, velocities in rev/s, joint angles in radians).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import can
import cantools

from kerchief.errors import CanProtocolError, ConfigError
from kerchief.fileio.safe_io import escaped, read_input

CANSIMPLE_NODE_SHIFT = 5
DEFAULT_MOTOR_NODES = (1, 2)
DEFAULT_ENCODER_FRAME_ID = 0x310
DEFAULT_REFERENCE_FRAME_ID = 0x311
CONTROLLER_MODES = {"waiting": 0, "high": 1, "low": 2, "stopped": 3}
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8

REQUIRED_ROLES = ("motor_cmd_1", "motor_cmd_2", "joint_1", "joint_2")
OPTIONAL_ROLES = (
    "motor_vel_ff_1",
    "motor_vel_ff_2",
    "motor_pos_1",
    "motor_pos_2",
    "motor_vel_1",
    "motor_vel_2",
    "axis_state_1",
    "axis_state_2",
    "axis_request_1",
    "axis_request_2",
    "encoder_sequence",
    "encoder_status",
    "cmd_alpha",
    "cmd_beta",
    "controller_mode",
)
ROLES = REQUIRED_ROLES + OPTIONAL_ROLES


@dataclass(frozen=True)
class SignalRef:
    """Where one role lives: DBC message and signal, bus id (None: the DBC's), scale."""

    message: str
    signal: str
    frame_id: int | None = None
    scale: float = 1.0


def _cansimple_signals(
    nodes: tuple[int, int], encoder_frame_id: int, reference_frame_id: int
) -> dict[str, SignalRef]:
    def on(node: int, cmd: int) -> int:
        return node << CANSIMPLE_NODE_SHIFT | cmd

    out: dict[str, SignalRef] = {}
    for i, node in enumerate(nodes, start=1):
        out[f"motor_cmd_{i}"] = SignalRef("Set_Input_Pos", "Input_Pos", on(node, 0x0C))
        out[f"motor_vel_ff_{i}"] = SignalRef("Set_Input_Pos", "Vel_FF", on(node, 0x0C))
        out[f"motor_pos_{i}"] = SignalRef("Get_Encoder_Estimates", "Pos_Estimate", on(node, 0x09))
        out[f"motor_vel_{i}"] = SignalRef("Get_Encoder_Estimates", "Vel_Estimate", on(node, 0x09))
        out[f"axis_state_{i}"] = SignalRef("Heartbeat", "Axis_State", on(node, 0x01))
        out[f"axis_request_{i}"] = SignalRef(
            "Set_Axis_State", "Axis_Requested_State", on(node, 0x07)
        )
    out["joint_1"] = SignalRef("Joint_Encoders", "Joint_1", encoder_frame_id)
    out["joint_2"] = SignalRef("Joint_Encoders", "Joint_2", encoder_frame_id)
    out["encoder_sequence"] = SignalRef("Joint_Encoders", "Sequence", encoder_frame_id)
    out["encoder_status"] = SignalRef("Joint_Encoders", "Status", encoder_frame_id)
    out["cmd_alpha"] = SignalRef("Wrist_Reference", "Cmd_Alpha", reference_frame_id)
    out["cmd_beta"] = SignalRef("Wrist_Reference", "Cmd_Beta", reference_frame_id)
    out["controller_mode"] = SignalRef("Wrist_Reference", "Mode", reference_frame_id)
    return out


@dataclass(frozen=True)
class ProtocolConfig:
    dbc_path: str | None = None  # None: the package's wrist.dbc
    signals: dict[str, SignalRef] = field(
        default_factory=lambda: _cansimple_signals(
            DEFAULT_MOTOR_NODES, DEFAULT_ENCODER_FRAME_ID, DEFAULT_REFERENCE_FRAME_ID
        )
    )

    @classmethod
    def cansimple(
        cls,
        motor_nodes: tuple[int, int] = DEFAULT_MOTOR_NODES,
        encoder_frame_id: int = DEFAULT_ENCODER_FRAME_ID,
        reference_frame_id: int = DEFAULT_REFERENCE_FRAME_ID,
    ) -> ProtocolConfig:
        nodes = tuple(int(n) for n in motor_nodes)
        if len(nodes) != 2 or len(set(nodes)) != 2:
            raise ConfigError(f"motor_nodes must be two different node ids, got {motor_nodes!r}")
        for n in nodes:
            if not 0 <= n <= 0x3F:
                raise ConfigError(f"ODrive node id must be in 0..63, got {n}")
        for name, fid in (
            ("encoder_frame_id", encoder_frame_id),
            ("reference_frame_id", reference_frame_id),
        ):
            if not 0 <= fid <= 0x7FF:
                raise ConfigError(f"{name} must be an 11-bit id, got {fid:#x}")
            if fid >> CANSIMPLE_NODE_SHIFT in nodes:
                raise ConfigError(
                    f"{name} {fid:#x} lies in the CANSimple range of node "
                    f"{fid >> CANSIMPLE_NODE_SHIFT}; choose another id or node"
                )
        if encoder_frame_id == reference_frame_id:
            raise ConfigError("encoder_frame_id and reference_frame_id must differ")
        return cls(None, _cansimple_signals(nodes, encoder_frame_id, reference_frame_id))

    @classmethod
    def from_dict(cls, data: dict, base_dir: Path | None = None) -> ProtocolConfig:
        """``{"dbc": path, "signals": {role: {"message", "signal", "frame_id"?, "scale"?}}}``."""
        if not isinstance(data, dict) or "signals" not in data:
            raise ConfigError("protocol config needs a 'signals' mapping of role -> signal")
        dbc = data.get("dbc")
        if dbc is not None and base_dir is not None and not Path(dbc).is_absolute():
            dbc = str(base_dir / dbc)
        signals = {}
        for role, ref in data["signals"].items():
            if not isinstance(ref, dict) or not {"message", "signal"} <= set(ref):
                raise ConfigError(f"protocol role {role!r} needs 'message' and 'signal'")
            signals[role] = SignalRef(
                str(ref["message"]),
                str(ref["signal"]),
                None if ref.get("frame_id") is None else int(ref["frame_id"]),
                float(ref.get("scale", 1.0)),
            )
        return cls(dbc, signals)


@dataclass
class _FrameSpec:
    frame_id: int
    message: cantools.database.Message
    roles: list[tuple[str, str, float]]  # (role, signal, scale)
    defaults: dict[str, float]
    min_length: int = 0  # the fewest bytes holding every signal (shorter frames are wrong)


def _signal_bytes(message: cantools.database.Message) -> int:
    """Bytes needed to hold every signal of ``message`` (a message with a big-endian signal
    takes no short form: all its bytes)."""
    need = 0
    for sig in message.signals:
        if sig.byte_order != "little_endian":
            return message.length
        need = max(need, (sig.start + sig.length - 1) // 8 + 1)
    return need


def _load_database(dbc_path: str | None):
    try:
        if dbc_path is None:
            text = resources.files("kerchief.control").joinpath("wrist.dbc").read_text()
            return cantools.database.load_string(text, database_format="dbc")
        # through the bounded opener (no /dev/zero, no FIFO); parsed as DBC whatever the name
        text = read_input(dbc_path, "DBC file").decode("utf-8", "replace")
        return cantools.database.load_string(text, database_format=_db_format(dbc_path))
    except (cantools.database.UnsupportedDatabaseFormatError, ValueError, KeyError) as exc:
        if isinstance(exc, ConfigError):
            raise
        why = " ".join(str(exc).split())[:300]
        raise ConfigError(f"DBC file {escaped(str(dbc_path))} cannot be parsed: {why}") from None


def _db_format(path: str) -> str:
    """cantools' format name from the file's extension; DBC when it has none (or another)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    return suffix if suffix in ("dbc", "kcd", "sym", "arxml", "cdd") else "dbc"


class WristProtocol:
    """Encodes and decodes the wrist's frames by role; one instance per bus configuration."""

    def __init__(self, config: ProtocolConfig | None = None) -> None:
        self.config = config or ProtocolConfig()
        db = _load_database(self.config.dbc_path)
        missing = [r for r in REQUIRED_ROLES if r not in self.config.signals]
        if missing:
            raise ConfigError(f"protocol config lacks the required role {missing[0]!r}")
        unknown = sorted(set(self.config.signals) - set(ROLES))
        if unknown:
            raise ConfigError(f"unknown protocol role {unknown[0]!r}; roles are {', '.join(ROLES)}")
        self._by_id: dict[int, _FrameSpec] = {}
        self._by_role: dict[str, tuple[_FrameSpec, str, float, float | None, float | None]] = {}
        for role, ref in self.config.signals.items():
            try:
                message = db.get_message_by_name(ref.message)
            except KeyError:
                raise ConfigError(f"role {role!r}: DBC has no message {ref.message!r}") from None
            names = {s.name for s in message.signals}
            if ref.signal not in names:
                raise ConfigError(
                    f"role {role!r}: message {ref.message!r} has no signal {ref.signal!r}"
                )
            if not (math.isfinite(ref.scale) and ref.scale != 0):
                raise ConfigError(f"role {role!r}: scale must be finite and non-zero")
            frame_id = message.frame_id if ref.frame_id is None else ref.frame_id
            spec = self._by_id.get(frame_id)
            if spec is None:
                defaults = {s.name: (s.initial or 0) for s in message.signals}
                spec = _FrameSpec(frame_id, message, [], defaults, _signal_bytes(message))
                self._by_id[frame_id] = spec
            elif spec.message.name != message.name:
                raise ConfigError(
                    f"bus id {frame_id:#x} is given to both {spec.message.name!r} and "
                    f"{message.name!r}; each id carries one message"
                )
            spec.roles.append((role, ref.signal, ref.scale))
            sig = message.get_signal_by_name(ref.signal)
            self._by_role[role] = (spec, ref.signal, ref.scale, sig.minimum, sig.maximum)

    @property
    def known_frame_ids(self) -> set[int]:
        return set(self._by_id)

    def frame_id(self, role: str) -> int:
        return self._by_role[role][0].frame_id

    def has_role(self, role: str) -> bool:
        return role in self._by_role

    def encode(self, values: dict[str, float], timestamp_s: float = 0.0) -> can.Message:
        """One frame carrying ``values`` (role -> kerchief units); all roles must share a frame.

        Signals of the frame not given keep their DBC initial value (0 when none). Values
        outside a signal's DBC range raise :class:`CanProtocolError` (never wrapped silently).
        """
        absent = [r for r in values if r not in self._by_role]
        if absent:
            raise ConfigError(f"this protocol config has no role {absent[0]!r}")
        specs = {id(self._by_role[r][0]) for r in values}
        if len(specs) != 1:
            raise CanProtocolError(f"roles {sorted(values)} do not all live in one frame")
        spec = self._by_role[next(iter(values))][0]
        data = dict(spec.defaults)
        for role, value in values.items():
            _, signal, scale, lo, hi = self._by_role[role]
            raw = value / scale
            if (
                not math.isfinite(raw)
                or (lo is not None and raw < lo)
                or (hi is not None and raw > hi)
            ):
                raise CanProtocolError(
                    f"{role}={value!r} does not fit signal {signal} range [{lo}, {hi}]"
                )
            data[signal] = raw
        payload = spec.message.encode(data, scaling=True, strict=False)
        return can.Message(
            timestamp=timestamp_s,
            arbitration_id=spec.frame_id,
            is_extended_id=spec.frame_id > 0x7FF,
            data=payload,
        )

    def decode(self, msg: can.Message, stats: DecodeStats | None = None) -> dict[str, float] | None:
        """Role values of one frame, or None (counted in ``stats``) for frames to skip."""
        if stats is not None:
            stats.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            if stats is not None:
                stats.remote_or_error += 1
            return None
        spec = self._by_id.get(msg.arbitration_id)
        if spec is None:
            if stats is not None:
                stats.unknown_ids[msg.arbitration_id] = (
                    stats.unknown_ids.get(msg.arbitration_id, 0) + 1
                )
            return None
        data = bytes(msg.data)
        length = spec.message.length
        if len(data) != length and msg.dlc == len(data) and spec.min_length <= len(data) < length:
            data = data + bytes(length - len(data))  # a short form holding every signal
        elif len(data) != length or msg.dlc != len(data):
            if stats is None:
                raise CanProtocolError(
                    f"frame {msg.arbitration_id:#x} ({spec.message.name}) has {len(data)} bytes "
                    f"(dlc {msg.dlc}); the DBC says {spec.message.length}"
                )
            stats.wrong_length[msg.arbitration_id] = (
                stats.wrong_length.get(msg.arbitration_id, 0) + 1
            )
            return None
        decoded = spec.message.decode(data, decode_choices=False, scaling=True)
        if stats is not None:
            stats.decoded += 1
        return {role: float(decoded[signal]) * scale for role, signal, scale in spec.roles}


@dataclass
class DecodeStats:
    """What a decode pass skipped: unknown ids and wrong-length frames, by bus id."""

    frames: int = 0
    decoded: int = 0
    remote_or_error: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    wrong_length: dict[int, int] = field(default_factory=dict)

    @property
    def unknown_frames(self) -> int:
        return sum(self.unknown_ids.values())

    @property
    def wrong_length_frames(self) -> int:
        return sum(self.wrong_length.values())

    def as_dict(self) -> dict:
        return {
            "frames": self.frames,
            "decoded": self.decoded,
            "remote_or_error": self.remote_or_error,
            "unknown_frames": self.unknown_frames,
            "unknown_ids": {f"{k:#x}": v for k, v in sorted(self.unknown_ids.items())},
            "wrong_length_frames": self.wrong_length_frames,
            "wrong_length_ids": {f"{k:#x}": v for k, v in sorted(self.wrong_length.items())},
        }
