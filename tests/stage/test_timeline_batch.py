"""Bulk CAN decoding and batch feeding of the timeline: the same numbers as cantools frame by
frame, and the same rows and per-frame values however the frames are cut into batches
(live pushes a control step's frames, a recorded session its whole log at once)."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from kerchief.control.bulk_decode import decode_columns
from kerchief.control.protocol import DecodeStats, WristProtocol
from kerchief.sim import SimParams
from kerchief.stage.simulate import IncrementalSimulator
from kerchief.stage.timeline import SessionTimeline, replay_can
from kerchief.twin.config import TwinConfig
from kerchief.twin.run import TwinRun

ENCODER_ID = 0x310


def _same(a: float, b: float) -> bool:
    """Equal bit for bit as floats: NaN with NaN, -0.0 apart from 0.0."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def _damaged(messages: list[can.Message]) -> list[can.Message]:
    """The twin's frames with what a real log holds besides: unknown ids, short and long
    frames, a damaged timestamp, a remote frame, frames out of time order, float32 NaN
    and -0.0 motor estimates and a 4-byte Set_Axis_State (a short form that decodes)."""
    out = list(messages)
    t = messages[len(messages) // 2].timestamp
    f32 = np.array([np.nan, -0.0], "<f4").tobytes()
    out[100:100] = [
        can.Message(timestamp=t, arbitration_id=0x123, data=b"12345678"),
        can.Message(timestamp=math.nan, arbitration_id=ENCODER_ID, data=bytes(8)),
        can.Message(timestamp=t, arbitration_id=ENCODER_ID, data=bytes(5)),
        can.Message(timestamp=t, arbitration_id=0x27, data=bytes([8, 0, 0, 0]), dlc=4),
        can.Message(timestamp=t, arbitration_id=0x29, data=f32),
        can.Message(timestamp=t, arbitration_id=0x2C, is_remote_frame=True, dlc=8),
        can.Message(timestamp=messages[50].timestamp, arbitration_id=ENCODER_ID, data=bytes(8)),
    ]
    return out


@pytest.fixture(scope="module")
def twin_messages():
    steps = TwinRun("accel", 1.5, 0, TwinConfig()).steps()
    return [m for s in steps for m in s.can_messages]


def test_bulk_decoding_gives_cantools_numbers_frame_for_frame(twin_messages):
    protocol = WristProtocol()
    messages = _damaged(twin_messages)
    one, bulk = DecodeStats(), DecodeStats()
    want = []
    for msg in messages:
        values = protocol.decode(msg, one)  # cantools, one frame at a time
        if values is not None and math.isfinite(msg.timestamp):
            want.append((round(msg.timestamp * 1e9), values))
    cols = decode_columns(protocol, messages, bulk)
    assert bulk.as_dict() == one.as_dict() and one.unknown_frames and one.wrong_length_frames
    assert cols.bad_timestamps == 1 and cols.t_ns.tolist() == [t for t, _ in want]
    for k, (_, values) in enumerate(want):
        assert {r for r in cols.rows if cols.carries(r)[k]} == set(values)
        for role, value in values.items():
            assert _same(cols.values_at(role, np.array([k]))[0], value), (k, role)
    assert any(math.isnan(v["motor_pos_1"]) for _, v in want if "motor_pos_1" in v)


def _fed(messages, cuts, motor_only=False) -> SessionTimeline:
    timeline = SessionTimeline()
    timeline.sim = IncrementalSimulator(timeline, SimParams(), seed=3, ensemble=2)
    if motor_only:  # an ODrive-only bus: rows from pairs of motor estimates
        messages = [m for m in messages if m.arbitration_id != ENCODER_ID]
    start = 0
    for end in [*cuts, len(messages)]:
        timeline.push_batch(messages[start:end])
        start = end
    timeline.end_can()
    return timeline


def _assert_same_rows(a: SessionTimeline, b: SessionTimeline) -> None:
    """The two timelines hold the same counts and the same rows in each of their series."""
    for attr in ("encoder_rows", "bad_timestamps", "drive_t0_ns", "_newest_msg_ns"):
        assert getattr(a, attr) == getattr(b, attr), attr
    for series in ("_encoder", "_motor", "_reference"):
        sa, sb = getattr(a, series), getattr(b, series)
        assert sa.t_ns == sb.t_ns and sa.dropped == sb.dropped
        assert all(map(_same, np.ravel(sa.values), np.ravel(sb.values)))


@pytest.mark.parametrize("motor_only", [False, True], ids=["joint_encoders", "motor_only"])
def test_any_cut_into_batches_gives_the_same_timeline(twin_messages, motor_only):
    messages = _damaged(twin_messages)
    n = len(messages)
    one_by_one = _fed(messages, list(range(1, n)), motor_only)
    rng = np.random.default_rng(0)
    steps = _fed(messages, sorted(rng.choice(n, 120, replace=False).tolist()), motor_only)
    t0 = round(twin_messages[0].timestamp * 1e9)
    frames = [t0 + k * 33_333_333 for k in range(-1, 46)]
    for other in (one_by_one, steps):
        bulk = _fed(messages, [], motor_only)  # read once per comparison: reading advances
        assert other.problems() == bulk.problems()  # before any frame is read (that counts)
        _assert_same_rows(bulk, other)
        assert other.stats.as_dict() == bulk.stats.as_dict()
        for t in frames:  # every signal column at every frame, and the simulator's state
            (va, fa), (vb, fb) = bulk.signals_at(t), other.signals_at(t)
            assert fa == fb and list(va) == list(vb)
            assert all(_same(va[c], vb[c]) for c in va), t
            sa, sb = bulk.simulated_at(t), other.simulated_at(t)
            assert (sa is None) == (sb is None)
            if sa is not None:
                assert sa[0] == sb[0] and np.array_equal(sa[1], sb[1])
        assert other.problems() == bulk.problems()
    assert bulk.drive_t0_ns is not None and bulk.flag_counts["wrist_late"] > 0
    rows = bulk._motor if motor_only else bulk._encoder
    assert len(rows.t_ns) > 40 and rows.dropped == (0 if motor_only else 1)


def _same_columns(a, b) -> bool:
    """Two decodings equal: frames, times, ids, damaged-time counts and every role's value
    and carried flag (a role no frame carries counts as absent)."""
    if not (np.array_equal(a.t_ns, b.t_ns) and np.array_equal(a.frame_id, b.frame_id)):
        return False
    if a.bad_timestamps != b.bad_timestamps or a.messages != b.messages:
        return False
    roles = {r for c in (a, b) for r, rows in c.rows.items() if rows.size}
    for role in roles:
        ca, cb = (c.carries(role) for c in (a, b))
        if not np.array_equal(ca, cb):
            return False
        va, vb = (c.values_at(role, np.flatnonzero(ca)) for c in (a, b))
        if not all(map(_same, va.tolist(), vb.tolist())):
            return False
    return True


def test_a_window_of_the_decoded_log_is_what_decoding_its_messages_alone_gives(twin_messages):
    """The recorded replay decodes the log once and pushes windows of it: each window must
    be what decoding just those messages gives (the damaged ones skipped and counted in
    the window they sit in), so the timeline sees what pushing the messages gave."""
    protocol = WristProtocol()
    messages = _damaged(twin_messages)
    whole = decode_columns(protocol, messages)
    assert whole.messages == len(messages) and whole.bad_timestamps == 1
    rng = np.random.default_rng(1)
    cuts = [0, *sorted(rng.choice(len(messages), 40, replace=False).tolist()), len(messages)]
    cuts += [len(messages) + 50]  # a window past the end is empty
    for lo, hi in zip(cuts, cuts[1:], strict=False):
        alone = decode_columns(protocol, messages[lo:hi])
        assert _same_columns(whole.window(lo, hi), alone), (lo, hi)
    damaged_at = next(i for i, m in enumerate(messages) if math.isnan(m.timestamp))
    assert whole.window(damaged_at, damaged_at + 1).bad_timestamps == 1
    assert whole.window(0, damaged_at).bad_timestamps == 0


def test_replaying_the_decoded_log_in_windows_gives_the_pushed_timeline(twin_messages):
    """replay_can (windows of one decoding) against pushing the same messages in the same
    chunks through push_batch: the same rows, counts, signals and simulator states."""
    messages = _damaged(twin_messages)
    chunk = 37
    pushed = _fed(messages, list(range(chunk, len(messages), chunk)))
    replayed = SessionTimeline()
    replayed.sim = IncrementalSimulator(replayed, SimParams(), seed=3, ensemble=2)
    pull = replay_can(replayed, decode_columns(replayed.protocol, messages), chunk=chunk)
    pull(2**62)  # the whole log: no frame is ready before its end
    assert replayed._ended
    _assert_same_rows(pushed, replayed)
    t0 = round(twin_messages[0].timestamp * 1e9)
    for t in [t0 + k * 33_333_333 for k in range(-1, 46)]:
        (va, fa), (vb, fb) = pushed.signals_at(t), replayed.signals_at(t)
        assert fa == fb and all(_same(va[c], vb[c]) for c in va), t
        sa, sb = pushed.simulated_at(t), replayed.simulated_at(t)
        assert (sa is None) == (sb is None)
        if sa is not None:
            assert sa[0] == sb[0] and np.array_equal(sa[1], sb[1])
    assert replayed.problems() == pushed.problems()
