"""A BLF log read as arrays (``read_blf(..., arrays=True)``, ``SessionReader.can_frames``:
what process decodes) against python-can's own messages of the same file (``read_blf``,
``can_messages``): the same frames field for field, the same counts, and the same problems
in the same words and order, on clean, foreign, hand-made and damaged logs."""

from __future__ import annotations

import shutil
import zlib
from pathlib import Path

import can
import numpy as np
import pytest
from can.io import blf

from kerchief.capture.can_io import CAN_LOG_NAME, CanLogWriter
from kerchief.capture.can_log_read import CanReadResult, read_blf
from kerchief.capture.session_reader import SessionReader
from kerchief.control.bulk_decode import RawFrames

DATA = Path(__file__).parents[1] / "data" / "can"
FIELDS = ("t_s", "ids", "dlc", "n", "bad", "word")


def _both(path: Path) -> tuple[tuple[RawFrames, CanReadResult], tuple[RawFrames, CanReadResult]]:
    want_r, got_r = CanReadResult(), CanReadResult()
    want = RawFrames.of(read_blf(path, want_r))
    got = RawFrames.joined([b for b in read_blf(path, got_r, arrays=True) if len(b)])
    return (want, want_r), (got, got_r)


def _assert_same(path: Path) -> RawFrames:
    (want, want_r), (got, got_r) = _both(path)
    for f in FIELDS:
        a, b = getattr(want, f), getattr(got, f)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f
    assert want.long == got.long
    assert [want.data(i) for i in range(len(want))] == [got.data(i) for i in range(len(got))]
    assert (want_r.count, want_r.first_t_s, want_r.last_t_s) == (
        got_r.count, got_r.first_t_s, got_r.last_t_s)  # fmt: skip
    assert want_r.problems.summary() == got_r.problems.summary()
    return want


def _messages(n: int) -> list[can.Message]:
    rng = np.random.default_rng(4)
    out = []
    for i in range(n):
        k = int(rng.integers(0, 9))
        out.append(can.Message(timestamp=1.7e9 + 0.0004 * i + 1e-9 * i, arbitration_id=
                               int(rng.integers(0, 0x7FF)), data=bytes(rng.integers(
                                   0, 256, k, dtype=np.uint8)), dlc=k))  # fmt: skip
    return out


def _write(path: Path, messages: list[can.Message]) -> Path:
    with can.BLFWriter(path) as w:
        for m in messages:
            w.on_message_received(m)
    return path


def test_a_long_log_of_classic_frames(tmp_path):
    """Many containers (objects spanning two), every DLC 0..8: the array path reads it."""
    frames = _assert_same(_write(tmp_path / "can.blf", _messages(20_000)))
    assert len(frames) == 20_000 and set(frames.n.tolist()) == set(range(9))


def test_remote_error_extended_and_fd_frames(tmp_path):
    """Frames the array path leaves to python-can (error and CAN FD objects) beside
    classic ones it reads itself: the same either way."""
    messages = _messages(3000)
    messages[10] = can.Message(timestamp=messages[10].timestamp, arbitration_id=0x1ABCDEF,
                               is_extended_id=True, data=b"\1\2\3")  # fmt: skip
    messages[20] = can.Message(timestamp=messages[20].timestamp, arbitration_id=0x55,
                               is_remote_frame=True, dlc=4)  # fmt: skip
    messages[2500] = can.Message(timestamp=messages[2500].timestamp, is_error_frame=True)
    messages[2600] = can.Message(timestamp=messages[2600].timestamp, arbitration_id=0x66,
                                 is_fd=True, data=bytes(range(24)))  # fmt: skip
    frames = _assert_same(_write(tmp_path / "can.blf", messages))
    assert frames.bad.sum() == 2 and frames.long and frames.ids[10] == 0x1ABCDEF


@pytest.mark.parametrize("name", ["test_CanMessage.blf", "test_CanFdMessage.blf"])
def test_python_cans_own_test_logs(name):
    _assert_same(DATA / name)


@pytest.mark.parametrize("keep", [0.3, 0.5, 0.71, 0.9])
def test_a_cut_log(tmp_path, keep):
    w = CanLogWriter(tmp_path / "full.blf", flush_interval_s=0.0)
    for m in _messages(400):
        w.write(m)
    w.close()
    data = (tmp_path / "full.blf").read_bytes()
    (tmp_path / "cut.blf").write_bytes(data[: int(len(data) * keep)])
    frames = _assert_same(tmp_path / "cut.blf")
    assert 0 < len(frames) < 400


def _container_log(path: Path, objects: bytes, compress: bool = True) -> Path:
    """python-can's file header (one message) and then one container of ``objects``."""
    _write(path, _messages(1))
    head = path.read_bytes()[: blf.FILE_HEADER_SIZE]
    method = blf.ZLIB_DEFLATE if compress else blf.NO_COMPRESSION
    body = blf.LOG_CONTAINER_STRUCT.pack(method, 0) + (zlib.compress(objects) if compress
                                                        else objects)  # fmt: skip
    obj = blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, 16 + len(body), blf.LOG_CONTAINER)
    path.write_bytes(head + obj + body + b"\0" * (len(body) % 4))
    return path


def _classic(ticks: int, dlc: int, data: bytes, *, time_flags: int = 2, size: int = 48,
             kind: int = blf.CAN_MESSAGE, can_id: int = 0x123, flags: int = 0) -> bytes:  # fmt: skip
    obj = blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 32, 1, size, kind)
    obj += blf.OBJ_HEADER_V1_STRUCT.pack(time_flags, 0, 0, ticks)
    obj += blf.CAN_MSG_STRUCT.pack(1, flags, dlc, can_id, data)
    return obj + b"\0" * (size - len(obj))


def test_hand_made_objects(tmp_path):
    """Ten-microsecond ticks, a DLC over 8, bytes past the DLC that must not count, a
    CAN_MESSAGE2, a larger object and padding between objects, a huge tick count."""
    objects = b"".join([
        _classic(123_456_789, 8, b"abcdefgh"),
        _classic(98_765, 3, b"xyzGARBG", time_flags=1),
        _classic(5, 12, b"12345678", kind=blf.CAN_MESSAGE2, size=56),
        _classic(7, 0, b"\xff" * 8, flags=blf.REMOTE_FLAG, can_id=0x8000_0456),
        _classic(9, 2, b"ok......", size=50) + b"\0\0",  # a size python-can pads past
        _classic(11, 1, b"z.......", can_id=0x7FF),
    ])  # fmt: skip
    frames = _assert_same(_container_log(tmp_path / "a.blf", objects))
    assert frames.n.tolist() == [8, 3, 8, 0, 2, 1] and frames.dlc[2] == 12
    assert frames.data(1) == b"xyz" and frames.bad.tolist() == [0, 0, 0, 1, 0, 0]
    _assert_same(_container_log(tmp_path / "b.blf", objects, compress=False))
    huge = _classic(2**60 + 1, 1, b"1.......") + _classic(3, 1, b"2.......")
    _assert_same(_container_log(tmp_path / "c.blf", huge))


@pytest.mark.parametrize("damage", ["zero_size", "no_object", "cut_object", "v2_header"])
def test_damaged_containers(tmp_path, damage):
    good = _classic(1000, 8, b"12345678") + _classic(2000, 8, b"abcdefgh")
    bad = {
        "zero_size": good + _classic(3000, 8, b"........", size=48)[:12] + b"\0" * 36,
        "no_object": good + b"JUNKJUNKJUNKJUNK" * 4 + _classic(3000, 8, b"12345678"),
        "cut_object": good + _classic(3000, 8, b"12345678")[:30],
        "v2_header": good + blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 32, 2, 56, 1)
        + blf.OBJ_HEADER_V2_STRUCT.pack(2, 0, 0, 4000) + blf.CAN_MSG_STRUCT.pack(
            1, 0, 2, 0x42, b"hi......"),
    }[damage]  # fmt: skip
    _assert_same(_container_log(tmp_path / "d.blf", bad))


def test_the_session_reader_names_time_going_backwards_alike(small_twin_session, tmp_path):
    session = tmp_path / "s"
    shutil.copytree(small_twin_session, session)
    messages = list(SessionReader(session).can_messages())
    t = [m.timestamp for m in messages]
    for k in (5, len(messages) // 2, len(messages) - 1):
        t[k] = t[k] - 0.05
    (session / CAN_LOG_NAME).unlink()
    with can.BLFWriter(session / CAN_LOG_NAME) as w:
        for m, ts in zip(messages, t, strict=True):
            m.timestamp = ts
            w.on_message_received(m)
    a, b = SessionReader(session), SessionReader(session)
    want, got = RawFrames.of(a.can_messages()), b.can_frames()
    assert all(np.array_equal(getattr(want, f), getattr(got, f))
               for f in FIELDS)  # fmt: skip
    assert a.problems.summary() == b.problems.summary()
    assert a.problems.counts["can_time_backwards"] == 3
    assert (a.can_result.count, a.can_result.last_t_s) == (
        b.can_result.count,
        b.can_result.last_t_s,
    )
