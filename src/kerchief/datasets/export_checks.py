"""What an export checks per session beyond the features: why a signal is missing (said from
the session itself), and that every episode of a dataset comes from the same rig.

A dataset's actions are motor commands in motor revolutions and its states encoder angles
and motor positions: their meaning depends on the rig's DBC, signal map, motor nodes, spool
radius and wrist geometry. Those are stored in ``meta/kerchief_rig.json`` when the dataset
is created; a session from another rig is refused with the fields that differ.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from kerchief.capture.rig import RIG_DIR, Rig
from kerchief.datasets import lerobot_format as fmt
from kerchief.datasets.session_input import SessionInput
from kerchief.errors import ConfigError

RIG_META_PATH = "meta/kerchief_rig.json"
# the rig fields that give the actions and states their units and meaning
RIG_FIELDS = (
    "can.dbc", "can.signals", "can.motor_nodes", "can.encoder_frame_id",
    "wrist.spool_radius_m", "wrist.d_m", "wrist.w_m", "wrist.theta_deg",
    "wrist.fingertip_offset_m",
)  # fmt: skip


def rig_identity(session_dir: str | os.PathLike) -> dict[str, Any]:
    """The :data:`RIG_FIELDS` of the rig a session was recorded with (kerchief's default rig
    for a session without one); the DBC by name and content hash."""
    rig = Rig.of_session(session_dir) or Rig()
    dump = json.loads(rig.fields.model_dump_json())
    out: dict[str, Any] = {}
    for field in RIG_FIELDS:
        group, name = field.split(".")
        out[field] = dump[group][name]
    if rig.can.dbc:
        data = (Path(session_dir) / RIG_DIR / rig.can.dbc).read_bytes()
        out["can.dbc"] = f"{rig.can.dbc} (sha256 {hashlib.sha256(data).hexdigest()[:12]})"
    else:
        out["can.dbc"] = "kerchief's wrist.dbc"
    return out


def rig_difference(expected: dict[str, Any], got: dict[str, Any]) -> str:
    """The fields where ``got`` differs from ``expected``, in words ('' when none)."""
    keys = [k for k in RIG_FIELDS if expected.get(k) != got.get(k)]
    return "; ".join(f"{k} {got.get(k)!r} here, {expected.get(k)!r} in the dataset" for k in keys)


def read_rig_meta(root: Path) -> dict[str, Any] | None:
    path = root / RIG_META_PATH
    if not path.is_file():
        return None  # a dataset written before kerchief stored its rig: not compared
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: unreadable ({err}); is it a kerchief dataset?") from None


def check_same_rig(session: SessionInput, expected: dict[str, Any], out: Path) -> None:
    diff = rig_difference(expected, rig_identity(session.path))
    if diff:
        raise ConfigError(
            f"{session.path}: recorded on another rig than the dataset {out} ({diff}): its "
            "actions and states would mean something else; export it into a separate dataset"
        )


def missing_signal_reason(session: SessionInput, key: str) -> str:
    """Why ``key`` has no valid value in any frame, from what the session holds."""
    if key not in (fmt.STATE_KEY, fmt.ACTION_KEY):
        return "no frame has a cloth mask with valid depth"
    what = "wrist state" if key == fmt.STATE_KEY else "motor commands"
    can_path = session.reader.can_path
    messages = sum(1 for _ in session.reader.can_messages()) if can_path.is_file() else 0
    if messages == 0:
        return f"no {what}: the session has no CAN traffic; record with CAN or attach a log (kerchief import can)"
    summary_path = session.reader.derived_dir / "summary.json"
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary = {}
    frames = len(session.metrics)
    if summary.get("wrist_source") is None:
        return (
            f"its {messages} CAN messages decode to no {what}: check the rig's can.dbc and "
            f"can.signals (kerchief info {session.path} lists the problems)"
        )
    samples = summary.get("tracking_samples")
    said = f" into {samples} wrist samples" if samples else ""
    return (
        f"its {messages} CAN messages decode{said}, but none of its {frames} frames lies "
        "within them: the recording is too short; record for longer"
    )
