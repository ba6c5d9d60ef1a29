import math

import can
import cantools
import pytest

from kerchief.control.protocol import ProtocolConfig, WristProtocol
from kerchief.control.wrist_log import decode_wrist_log, decode_wrist_log_file
from kerchief.errors import CanProtocolError, ConfigError

# One frame of every type the wrist uses, with the role values it carries.
FRAMES = [
    {"motor_cmd_1": 0.125, "motor_vel_ff_1": 1.5},
    {"motor_cmd_2": -0.25, "motor_vel_ff_2": -3.2},
    {"motor_pos_1": 0.0625, "motor_vel_1": 2.5},
    {"motor_pos_2": -1.0, "motor_vel_2": 0.0},
    {"axis_state_1": 8},
    {"axis_state_2": 1},
    {"axis_request_1": 1},
    {"axis_request_2": 8},
    {"cmd_alpha": -3.1, "cmd_beta": 0.2, "controller_mode": 2},
    {"joint_1": 0.123456, "joint_2": -0.654321, "encoder_sequence": 7},
]


def make_messages(proto):
    return [proto.encode(values, 1.7e9 + 0.001 * i) for i, values in enumerate(FRAMES)]


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_every_frame_type_round_trips_through_python_can_logs(tmp_path, suffix):
    proto = WristProtocol()
    sent = make_messages(proto)
    path = tmp_path / f"log{suffix}"
    writer = can.BLFWriter(path) if suffix == ".blf" else can.ASCWriter(path)
    for msg in sent:
        writer.on_message_received(msg)
    writer.stop()
    reader = (
        can.BLFReader(path) if suffix == ".blf" else can.ASCReader(path, relative_timestamp=False)
    )
    back = list(reader)
    assert len(back) == len(sent)
    for msg, original, values in zip(back, sent, FRAMES, strict=True):
        assert msg.arbitration_id == original.arbitration_id
        assert bytes(msg.data) == bytes(original.data)
        assert msg.timestamp == pytest.approx(original.timestamp, abs=2e-6)
        decoded = proto.decode(msg)
        for role, value in values.items():
            assert decoded[role] == pytest.approx(value, abs=1e-6), role


def test_default_ids_are_cansimple():
    proto = WristProtocol(ProtocolConfig.cansimple((3, 5)))
    assert proto.frame_id("motor_cmd_1") == 3 << 5 | 0x0C
    assert proto.frame_id("motor_pos_2") == 5 << 5 | 0x09
    assert proto.frame_id("axis_state_1") == 3 << 5 | 0x01
    assert proto.frame_id("joint_1") == 0x310
    msg = proto.encode({"motor_cmd_1": 2.0, "motor_vel_ff_1": 0.5})
    db = cantools.database.load_file(
        str(__import__("kerchief.control", fromlist=["x"]).__path__[0] + "/wrist.dbc")
    )
    raw = db.get_message_by_name("Set_Input_Pos").decode(msg.data)
    assert raw["Input_Pos"] == 2.0 and raw["Vel_FF"] == pytest.approx(0.5)


def test_unknown_ids_are_counted_and_skipped_wrong_lengths_flagged():
    proto = WristProtocol()
    good = make_messages(proto)
    enc = proto.encode({"joint_1": 0.1, "joint_2": 0.2}, 1.7e9 + 1)
    short = can.Message(timestamp=1.7e9 + 2, arbitration_id=0x310, data=bytes(enc.data)[:6])
    lying_dlc = can.Message(timestamp=1.7e9 + 3, arbitration_id=0x310, data=bytes(enc.data), dlc=6)
    unknown = [
        can.Message(timestamp=1.7e9 + 4, arbitration_id=0x123, data=b"\x00" * 8),
        can.Message(timestamp=1.7e9 + 5, arbitration_id=0x123, data=b"\x01"),
        can.Message(timestamp=1.7e9 + 6, arbitration_id=0x1ABCDE, is_extended_id=True, data=b""),
    ]
    log = decode_wrist_log(good + [enc, short, lying_dlc] + unknown, proto)
    assert log.stats.unknown_ids == {0x123: 2, 0x1ABCDE: 1}
    assert log.stats.wrong_length == {0x310: 2}
    assert len(log) == 2  # the two good joint-encoder frames only
    assert log.columns["joint_1"][-1] == pytest.approx(0.1)
    assert log.columns["t_ns"].dtype.kind == "i"
    with pytest.raises(CanProtocolError, match="6 bytes"):
        proto.decode(short)


def test_log_columns_hold_latest_values_and_derive_joint_angles(tmp_path):
    proto = WristProtocol()
    path = tmp_path / "x.blf"
    with can.Logger(str(path)) as logger:
        for msg in make_messages(proto):
            logger.on_message_received(msg)
    log = decode_wrist_log_file(path, protocol=proto)
    c = log.columns
    assert len(log) == 1
    assert c["motor_cmd_1"][0] == 0.125 and c["motor_vel_1"][0] == 2.5
    assert c["motor_cmd_2"][0] == -0.25 and c["motor_pos_2"][0] == -1.0
    assert c["motor_pos_1"][0] == 0.0625
    assert c["cmd_alpha"][0] == pytest.approx(-3.1) and c["cmd_beta"][0] == pytest.approx(0.2)
    assert math.isfinite(c["meas_beta"][0]) and math.isfinite(c["motor_cmd_beta"][0])
    with pytest.raises(Exception, match="does not exist"):
        decode_wrist_log_file(tmp_path / "missing.blf")


def test_out_of_range_values_are_refused_not_wrapped():
    proto = WristProtocol()
    with pytest.raises(CanProtocolError, match="Vel_FF"):
        proto.encode({"motor_cmd_1": 0.0, "motor_vel_ff_1": 100.0})
    with pytest.raises(CanProtocolError, match="one frame"):
        proto.encode({"motor_cmd_1": 0.0, "motor_cmd_2": 0.0})
    with pytest.raises(ConfigError, match="no role"):
        proto.encode({"bogus": 1.0})


USER_DBC = """VERSION ""
NS_ :
BS_:
BU_: Host M
BO_ 321 M1_Target: 4 Host
 SG_ Deg : 0|32@1- (0.001,0) [-1000000|1000000] "deg" M
BO_ 322 M2_Target: 4 Host
 SG_ Deg : 0|32@1- (0.001,0) [-1000000|1000000] "deg" M
BO_ 400 Enc: 4 M
 SG_ A : 0|16@1- (0.0001,0) [-3.2|3.2] "rad" Host
 SG_ B : 16|16@1- (0.0001,0) [-3.2|3.2] "rad" Host
"""


def test_user_dbc_and_signal_mapping(tmp_path):
    (tmp_path / "mine.dbc").write_text(USER_DBC)
    cfg = ProtocolConfig.from_dict(
        {
            "dbc": "mine.dbc",
            "signals": {
                "motor_cmd_1": {"message": "M1_Target", "signal": "Deg", "scale": 1 / 360},
                "motor_cmd_2": {"message": "M2_Target", "signal": "Deg", "scale": 1 / 360},
                "joint_1": {"message": "Enc", "signal": "A"},
                "joint_2": {"message": "Enc", "signal": "B"},
            },
        },
        base_dir=tmp_path,
    )
    proto = WristProtocol(cfg)
    m1 = proto.encode({"motor_cmd_1": 0.5})  # half a revolution = 180 degrees on the wire
    assert m1.arbitration_id == 321
    assert cantools.database.load_string(USER_DBC).decode_message(321, m1.data)[
        "Deg"
    ] == pytest.approx(180)
    enc = proto.encode({"joint_1": 0.1, "joint_2": 0.0}, 5.0)
    log = decode_wrist_log([m1, enc], proto)
    assert log.columns["motor_cmd_1"][0] == pytest.approx(0.5)
    assert log.columns["meas_beta"][0] == pytest.approx(0.1, abs=1e-4)
    # no reference frame on this bus: cmd angles come from the motor commands
    assert math.isnan(log.columns["cmd_beta"][0])  # motor 2 never commanded yet


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda s: s.pop("joint_2"), "joint_2"),
        (
            lambda s: s.__setitem__("wat", {"message": "Enc", "signal": "A"}),
            "unknown protocol role",
        ),
        (lambda s: s.__setitem__("joint_2", {"message": "Nope", "signal": "A"}), "no message"),
        (lambda s: s.__setitem__("joint_2", {"message": "Enc", "signal": "Z"}), "no signal"),
        (
            lambda s: s.__setitem__(
                "motor_cmd_2", {"message": "Enc", "signal": "A", "frame_id": 321}
            ),
            "bus id",
        ),
    ],
)
def test_bad_protocol_configs_are_refused(tmp_path, mutate, match):
    (tmp_path / "mine.dbc").write_text(USER_DBC)
    signals = {
        "motor_cmd_1": {"message": "M1_Target", "signal": "Deg"},
        "motor_cmd_2": {"message": "M2_Target", "signal": "Deg"},
        "joint_1": {"message": "Enc", "signal": "A"},
        "joint_2": {"message": "Enc", "signal": "B"},
    }
    mutate(signals)
    with pytest.raises(ConfigError, match=match):
        WristProtocol(ProtocolConfig.from_dict({"dbc": "mine.dbc", "signals": signals}, tmp_path))


def test_bad_cansimple_settings():
    with pytest.raises(ConfigError, match="two different"):
        ProtocolConfig.cansimple((1, 1))
    with pytest.raises(ConfigError, match="0..63"):
        ProtocolConfig.cansimple((1, 64))
    with pytest.raises(ConfigError, match="encoder_frame_id"):
        ProtocolConfig.cansimple((1, 24), encoder_frame_id=0x310)
    with pytest.raises(ConfigError, match="does not exist"):
        WristProtocol(ProtocolConfig(dbc_path="/nonexistent.dbc"))
