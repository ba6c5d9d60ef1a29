"""Damaged CAN logs: garbage is skipped and counted, a bad import never replaces a good log,
and no log, however small, can make the reader use unbounded memory or loop forever."""

from __future__ import annotations

import itertools
import struct
import tracemalloc
import zlib
from pathlib import Path

import can
import numpy as np
import pytest
from can.io import blf

from kerchief.capture.can_io import CanLogWriter
from kerchief.capture.can_log_read import CanReadResult, import_can_log, read_blf
from kerchief.capture.can_readers import MAX_BLF_CONTAINER_BYTES
from kerchief.errors import DataError

DATA = Path(__file__).parents[1] / "data" / "can"
ASC_MESSAGES = 20  # tests/data/can/README.md: hand count of logfile.asc


def _messages(n: int, seed: int = 0) -> list[can.Message]:
    rng = np.random.default_rng(seed)
    return [
        can.Message(
            timestamp=1.7e9 + 0.01 * i,
            arbitration_id=int(rng.integers(0, 0x7FF)),
            is_extended_id=False,
            data=bytes(rng.integers(0, 256, 8, dtype=np.uint8)),
            channel=0,
        )
        for i in range(n)
    ]


def _write_asc(path: Path, msgs: list[can.Message]) -> list[str]:
    with can.ASCWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    return path.read_text().splitlines(keepends=True)


def _good_blf(path: Path, n: int = 5) -> bytes:
    with can.BLFWriter(path) as w:
        for m in _messages(n, seed=9):
            w.on_message_received(m)
    return path.read_bytes()


def _blf_with_container(path: Path, payload: bytes, method: int = blf.ZLIB_DEFLATE) -> Path:
    """A BLF file header (python-can's own) followed by one hand-made log container."""
    header = blf.FILE_HEADER_STRUCT.size
    with can.BLFWriter(path) as w:
        w.on_message_received(_messages(1)[0])
    head = path.read_bytes()[: blf.FILE_HEADER_SIZE]
    assert len(head) >= header
    body = blf.LOG_CONTAINER_STRUCT.pack(method, 0) + payload
    obj = blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, 16 + len(body), blf.LOG_CONTAINER)
    path.write_bytes(head + obj + body + b"\0" * (len(body) % 4))
    return path


@pytest.mark.parametrize(
    "content", [b"", b"\x00" * 10, bytes(np.random.default_rng(1).integers(0, 256, 4096, np.uint8))]
)
def test_import_of_an_empty_or_random_log_keeps_the_good_one(tmp_path, content):
    good = _good_blf(tmp_path / "can.blf")
    (tmp_path / "bad.asc").write_bytes(content)
    with pytest.raises(DataError, match="no CAN messages could be read.*left as it was"):
        import_can_log(tmp_path / "bad.asc", tmp_path / "can.blf", replace=True)
    assert (tmp_path / "can.blf").read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.asc", "can.blf"]  # no temp left


def test_a_garbage_line_in_the_middle_is_skipped_and_counted(tmp_path):
    lines = (DATA / "logfile.asc").read_bytes().splitlines(keepends=True)
    middle = next(i for i, ln in enumerate(lines) if b"6F9" in ln)  # a data frame mid-file
    damaged = [*lines[:middle], b"  17.5 1  1F3  Rx d 8 zz \xff\xfe 00\n", b"\x00\x01garbage\x02\n"]
    (tmp_path / "g.asc").write_bytes(b"".join(damaged + lines[middle:]))
    result = import_can_log(tmp_path / "g.asc", tmp_path / "new.blf")
    assert result.count == ASC_MESSAGES  # every message on both sides of the garbage
    assert result.problems.counts["can_log_garbage"] == 2
    clean = list(read_blf(_import(DATA / "logfile.asc", tmp_path / "clean.blf")))
    back = list(read_blf(tmp_path / "new.blf"))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in clean
    ]


def _import(src: Path, dst: Path) -> Path:
    import_can_log(src, dst)
    return dst


def test_a_log_replaces_an_existing_one_only_with_replace(tmp_path):
    lines = _write_asc(tmp_path / "w.asc", _messages(30, seed=3))
    at = next(i for i, ln in enumerate(lines) if " Rx " in ln or " Tx " in ln) + 10
    lines.insert(at, "   1.5 1  1F3  Rx d 8 qq 00\n")  # a frame line that does not parse
    (tmp_path / "w.asc").write_text("".join(lines))
    good = _good_blf(tmp_path / "can.blf")
    with pytest.raises(DataError, match=r"already holds a CAN log.*--replace.*--append"):
        import_can_log(tmp_path / "w.asc", tmp_path / "can.blf")
    assert (tmp_path / "can.blf").read_bytes() == good
    result = import_can_log(tmp_path / "w.asc", tmp_path / "can.blf", replace=True)
    assert result.count == 30 and len(list(read_blf(tmp_path / "can.blf"))) == 30
    assert result.problems.counts["can_log_garbage"] == 1


def test_a_frame_with_fewer_bytes_than_its_dlc_is_damaged_not_padded(tmp_path):
    msgs = _messages(12, seed=4)
    lines = _write_asc(tmp_path / "d.asc", msgs)
    k = next(i for i, ln in enumerate(lines) if f"{msgs[5].arbitration_id:X}" in ln.split())
    parts = lines[k].split(" d 8 ")
    lines[k] = parts[0] + " d 8 " + " ".join(parts[1].split()[:3]) + "\n"  # 3 of 8 bytes
    (tmp_path / "d.asc").write_text("".join(lines))
    result = import_can_log(tmp_path / "d.asc", tmp_path / "can.blf")
    assert result.count == 11 and result.problems.counts["can_message_damaged"] == 1
    back = list(read_blf(tmp_path / "can.blf"))
    expected = [m for i, m in enumerate(msgs) if i != 5]
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in expected
    ]


@pytest.mark.parametrize(
    "content, why",
    [
        (b"", "empty"),
        (b"LOGG\x90\x00", "shorter than a BLF file header"),
        (bytes(np.random.default_rng(2).integers(0, 256, 3000, np.uint8)), "not a BLF file"),
    ],
)
def test_an_unreadable_session_log_is_a_named_problem(tmp_path, content, why):
    (tmp_path / "can.blf").write_bytes(content)
    result = CanReadResult()
    assert list(read_blf(tmp_path / "can.blf", result)) == []
    assert result.problems.counts["can_log_unreadable"] == 1
    assert why in result.problems.messages[0]
    with pytest.raises(DataError, match=why):  # as an import source it is refused
        import_can_log(tmp_path / "can.blf", tmp_path / "out.blf")


def test_a_zlib_bomb_container_is_refused_within_bounded_memory(tmp_path):
    payload = zlib.compress(b"\0" * (4 * MAX_BLF_CONTAINER_BYTES), 9)  # ~64 MiB from ~65 kB
    path = _blf_with_container(tmp_path / "bomb.blf", payload)
    assert path.stat().st_size < 200_000
    result = CanReadResult()
    tracemalloc.start()
    try:
        msgs = list(read_blf(path, result))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert msgs == [] and result.problems.counts["can_log_corrupt"] == 1
    assert "inflates beyond" in result.problems.messages[-1]
    assert peak < 2.5 * MAX_BLF_CONTAINER_BYTES


def test_objects_of_impossible_sizes_end_the_read(tmp_path):
    # a CAN message object declaring size 0: python-can's loop would yield it forever
    msg = blf.CAN_MSG_STRUCT.pack(1, 0, 8, 0x123, b"\1" * 8)
    inner = blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 32, 1, 0, blf.CAN_MESSAGE)
    inner += blf.OBJ_HEADER_V1_STRUCT.pack(2, 0, 0, 0) + msg
    path = _blf_with_container(tmp_path / "zero.blf", inner, method=blf.NO_COMPRESSION)
    result = CanReadResult()
    assert len(list(itertools.islice(read_blf(path, result), 1000))) == 0
    assert "declares 0 bytes" in " ".join(result.problems.messages)
    # and a top-level object claiming 4 GiB is not read into memory
    raw = bytearray(_good_blf(tmp_path / "big.blf"))
    struct.pack_into("<L", raw, blf.FILE_HEADER_SIZE + 8, 0xFFFFFFF0)
    (tmp_path / "big.blf").write_bytes(bytes(raw))
    result = CanReadResult()
    assert list(read_blf(tmp_path / "big.blf", result)) == []
    assert "declares 4294967280 bytes" in " ".join(result.problems.messages)


def test_a_log_writer_killed_before_its_first_container_leaves_a_valid_file(tmp_path):
    w = CanLogWriter(tmp_path / "can.blf", flush_interval_s=60.0)
    w.write(_messages(1)[0])  # buffered, not flushed: as at a kill -9 in the first second
    snapshot = tmp_path / "snapshot.blf"
    snapshot.write_bytes((tmp_path / "can.blf").read_bytes())
    result = CanReadResult()
    assert list(read_blf(snapshot, result)) == [] and not result.problems
    assert snapshot.stat().st_size == blf.FILE_HEADER_SIZE
    w.close()
    assert len(list(read_blf(tmp_path / "can.blf"))) == 1


def test_an_unreadable_old_log_does_not_need_replace(tmp_path):
    lines = _write_asc(tmp_path / "w.asc", _messages(8, seed=5))
    lines.insert(len(lines) - 2, "   1.5 1  1F3  Rx d 8 qq 00\n")
    (tmp_path / "w.asc").write_text("".join(lines))
    (tmp_path / "can.blf").write_bytes(b"")  # what a kill -9 of an old recorder left
    result = import_can_log(tmp_path / "w.asc", tmp_path / "can.blf")
    assert result.count == 8 and result.problems.counts["can_log_garbage"] == 1
    assert len(list(read_blf(tmp_path / "can.blf"))) == 8
