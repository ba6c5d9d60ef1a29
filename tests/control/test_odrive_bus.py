"""Real ODrive buses: kerchief's DBC against ODrive's own CANSimple DBC, the 4-byte
Set_Axis_State some clients send, and a wrist log from ODrive traffic alone."""

import dataclasses
import hashlib
import struct
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from kerchief.control.axis_sweep import make_wrist_strategy
from kerchief.control.closed_loop import run_closed_loop
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.protocol import ProtocolConfig, WristProtocol
from kerchief.control.simulated_wrist import WristDynamics
from kerchief.control.wrist_log import (
    SOURCE_JOINT_ENCODERS,
    SOURCE_MOTOR_ENCODERS,
    decode_wrist_log,
    fingertip_tracking,
)
from kerchief.errors import CanProtocolError
from kerchief.stage.timeline import SessionTimeline

# ODrive's own CANSimple DBC, tools/odrive-cansimple.dbc (VERSION "0.5.6") in
# https://github.com/odriverobotics/ODrive at e2df8e9e74655144819a3734e2e99e1aa44d8bd7 (MIT):
# command id, frame length and (start bit, bits, float) of every signal kerchief uses, all
# little-endian with scale 1 but Vel_FF (0.001 rev/s). See tests/data/README.md.
ODRIVE_CANSIMPLE = {
    "Heartbeat": (0x01, 8, {"Axis_State": (32, 8, False)}),
    "Set_Axis_State": (0x07, 8, {"Axis_Requested_State": (0, 32, False)}),
    "Get_Encoder_Estimates": (
        0x09,
        8,
        {"Pos_Estimate": (0, 32, True), "Vel_Estimate": (32, 32, True)},
    ),
    "Set_Input_Pos": (0x0C, 8, {"Input_Pos": (0, 32, True), "Vel_FF": (32, 16, False)}),
}
KERCHIEF_DBC = Path(__import__("kerchief.control", fromlist=["x"]).__path__[0]) / "wrist.dbc"
ENCODER_ID = 0x310
# ODrive's file itself is fetched data, never committed: looked for beside the checkout
ODRIVE_DBC_NAME = "odrive-cansimple.dbc"
ODRIVE_DBC_SHA256 = "4db07a4cef0ee1a87cfbfc779cabd7db3176072c688a694e3b8842c2dd9bcb55"
ODRIVE_DBC_DIRS = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "odrive",
    Path(__file__).parents[1] / "data" / "odrive",
)


def test_the_transcribed_layouts_are_odrives_own_dbc():
    """The table above against ODrive's DBC file, where a copy of it is available."""
    for folder in ODRIVE_DBC_DIRS:
        path = folder / ODRIVE_DBC_NAME
        if path.is_file():
            break
    else:
        where = " or ".join(str(d) for d in ODRIVE_DBC_DIRS)
        pytest.skip(f"ODrive's {ODRIVE_DBC_NAME} (see tests/data/README.md) is in neither {where}")
    assert hashlib.sha256(path.read_bytes()).hexdigest() == ODRIVE_DBC_SHA256
    odrive = cantools.database.load_file(str(path))
    for name, (cmd, length, signals) in ODRIVE_CANSIMPLE.items():
        for axis in range(8):  # every axis's message, node id << 5 | command
            msg = odrive.get_message_by_name(f"Axis{axis}_{name}")
            assert (msg.frame_id, msg.length) == (axis << 5 | cmd, length), msg.name
            for sig_name, (start, bits, is_float) in signals.items():
                sig = msg.get_signal_by_name(sig_name)
                got = (sig.start, sig.length, sig.is_float, sig.byte_order)
                assert got == (start, bits, is_float, "little_endian"), (msg.name, sig_name)
                assert sig.scale == (0.001 if sig_name == "Vel_FF" else 1.0)


def test_kerchief_dbc_lays_out_the_odrive_frames_as_odrive_does():
    ours = cantools.database.load_file(str(KERCHIEF_DBC))
    used = {(ref.message, ref.signal) for ref in ProtocolConfig().signals.values()}
    for name, (cmd, length, signals) in ODRIVE_CANSIMPLE.items():
        mine = ours.get_message_by_name(name)
        assert (mine.frame_id & 0x1F, mine.length) == (cmd, length), name
        for sig_name, (start, bits, is_float) in signals.items():
            assert (name, sig_name) in used  # kerchief reads or writes it
            sig = mine.get_signal_by_name(sig_name)
            got = (sig.start, sig.length, sig.is_float, sig.byte_order)
            assert got == (start, bits, is_float, "little_endian"), (name, sig_name)
            assert sig.scale == (0.001 if sig_name == "Vel_FF" else 1.0)


def test_set_axis_state_decodes_in_odrives_8_byte_and_the_short_4_byte_form():
    proto = WristProtocol()
    frame_id = proto.frame_id("axis_request_2")
    full = struct.pack("<I4x", 8)  # CLOSED_LOOP_CONTROL as ODrive lays it out: uint32 + 4 pad
    assert bytes(proto.encode({"axis_request_2": 8}).data) == full
    for payload in (full, full[:4]):
        msg = can.Message(arbitration_id=frame_id, data=payload, is_extended_id=False)
        assert proto.decode(msg) == {"axis_request_2": 8.0}
    with pytest.raises(CanProtocolError, match="3 bytes"):
        proto.decode(can.Message(arbitration_id=frame_id, data=full[:3], is_extended_id=False))
    # a short frame that would cut a signal is still a wrong length
    enc = proto.encode({"joint_1": 0.1, "joint_2": 0.2})
    with pytest.raises(CanProtocolError):
        proto.decode(can.Message(arbitration_id=ENCODER_ID, data=bytes(enc.data)[:6]))


@pytest.fixture(scope="module")
def rigid_run():
    """A wrist whose tendons neither stretch nor play, so the motor positions say exactly
    where the joint is (up to the tendons' small dynamic stretch)."""
    dyn = dataclasses.replace(
        WristDynamics(),
        tendon_stretch_m=(0.0, 0.0),
        backlash_m=0.0,
        coulomb_mps2=0.0,
        viscous_per_s=0.0,
        tendon_natural_hz=80.0,
        substep_hz=16000.0,
    )
    return run_closed_loop(make_wrist_strategy("accel"), 2.0, dynamics=dyn, keep_messages=True)


def test_an_odrive_only_bus_gives_a_motor_derived_wrist_log(rigid_run):
    full = rigid_run.log
    odrive_only = [m for m in rigid_run.messages if m.arbitration_id != ENCODER_ID]
    log = decode_wrist_log(odrive_only)
    assert full.source == SOURCE_JOINT_ENCODERS and log.source == SOURCE_MOTOR_ENCODERS
    c = log.columns
    n_estimates = sum(1 for m in odrive_only if m.arbitration_id & 0x1F == 0x09)
    assert len(log) == n_estimates // 2 > 0  # one row per pair of Get_Encoder_Estimates
    assert np.isnan(c["joint_1"]).all()
    ok = np.isfinite(c["meas_beta"])
    assert ok.all()
    # the joint encoders, interpolated at the estimate times, agree with the motor path
    t = full.columns["t_ns"]
    alpha = np.interp(c["t_ns"][ok], t, np.unwrap(full.columns["meas_alpha"]))
    beta = np.interp(c["t_ns"][ok], t, full.columns["meas_beta"])
    d = fingertip_position_m(c["meas_alpha"][ok], c["meas_beta"][ok]) - fingertip_position_m(
        alpha, beta
    )
    assert 1e3 * np.sqrt(np.mean(np.sum(d * d, axis=1))) < 0.6
    tracking = fingertip_tracking(log)
    assert tracking["samples"] > 0 and tracking["tracking_rmse_mm"] < 3.0


def test_the_timeline_falls_back_to_the_motors_until_an_encoder_frame(rigid_run):
    msgs = rigid_run.messages
    timeline = SessionTimeline()
    odrive_only = [m for m in msgs if m.arbitration_id != ENCODER_ID]
    for msg in odrive_only[: len(odrive_only) // 2]:
        timeline.push_can(msg)
    assert timeline.encoder_rows == 0
    batch = decode_wrist_log(odrive_only)
    k = len(batch) // 3
    t_ns = int(batch.columns["t_ns"][k])  # a motor row: the batch decoder's motor angles
    got, flags = timeline.signals_at(t_ns)
    assert got["meas_beta_rad"] == pytest.approx(batch.columns["meas_beta"][k], abs=1e-12)
    assert flags == [] and np.isnan(got["joint_1_rad"])
    for msg in msgs:  # joint-encoder frames arrive: frames after the first one use them
        timeline.push_can(msg)
    assert timeline.encoder_rows > 0
    t_late = round(msgs[-100].timestamp * 1e9)
    assert np.isfinite(timeline.signals_at(t_late)[0]["joint_1_rad"])
