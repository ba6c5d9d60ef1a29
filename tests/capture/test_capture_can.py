import shutil
import time
from pathlib import Path

import can
import pytest

from kerchief.capture.can_io import BusReader, CanLogWriter, open_bus, parse_interface
from kerchief.capture.can_log_read import CanReadResult, import_can_log, iter_log, read_blf
from kerchief.errors import ConfigError, DataError

DATA = Path(__file__).parents[1] / "data" / "can"
# counts established independently of python-can's readers (see tests/data/can/README.md)
EXPECTED = {
    "logfile.asc": 20,
    "test_CanMessage.blf": 2,
    "test_CanFdMessage.blf": 2,
    "test_CanMessage_V1_1.trc": 11,
    "test_CanMessage_V2_1.trc": 11,
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_logs_from_other_tools_import_with_counts(tmp_path, name):
    result = import_can_log(DATA / name, tmp_path / "can.blf")
    assert result.count == EXPECTED[name]
    assert not result.problems
    back = list(read_blf(tmp_path / "can.blf"))
    assert len(back) == EXPECTED[name]
    original = list(iter_log(DATA / name, CanReadResult()))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in original]
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in original]


def test_asc_timestamps_stay_absolute():
    msgs = list(iter_log(DATA / "logfile.asc", CanReadResult()))
    # the file's header says "timestamps absolute" with a 2017 start date
    assert msgs[0].timestamp > 1.5e9


def test_truncated_text_log_is_counted_and_flagged(tmp_path):
    text = (DATA / "test_CanMessage_V2_1.trc").read_text()
    cut = text[: text.index("00 00 00 00", text.index("     11 ")) + 5]  # mid data bytes
    (tmp_path / "cut.trc").write_text(cut)
    result = import_can_log(tmp_path / "cut.trc", tmp_path / "can.blf")
    # lines 1-10 are whole; line 2 is a status line, line 11 is cut: 9 messages
    assert result.count == 9
    assert result.problems.counts["can_log_truncated"] == 1
    assert len(list(read_blf(tmp_path / "can.blf"))) == 9


def test_truncated_blf_reads_a_clean_prefix(tmp_path):
    w = CanLogWriter(tmp_path / "full.blf", flush_interval_s=0.0)
    for i in range(300):
        w.write(can.Message(timestamp=i * 0.01, arbitration_id=i % 64, data=[i % 256] * 8))
    w.close()
    data = (tmp_path / "full.blf").read_bytes()
    (tmp_path / "cut.blf").write_bytes(data[: len(data) * 2 // 3])
    result = CanReadResult()
    msgs = list(read_blf(tmp_path / "cut.blf", result))
    assert 0 < len(msgs) < 300
    assert result.problems.counts["can_log_truncated"] >= 1
    assert [m.data[0] for m in msgs] == [i % 256 for i in range(len(msgs))]


@pytest.mark.parametrize("cut", [10, 40, 200, 300])
def test_truncated_foreign_blf_is_flagged(tmp_path, cut):
    data = (DATA / "test_CanFdMessage.blf").read_bytes()
    (tmp_path / "cut.blf").write_bytes(data[: len(data) - cut])
    if cut == 300:  # both messages lost: nothing to attach, so nothing is written
        with pytest.raises(DataError, match="no CAN messages could be read"):
            import_can_log(tmp_path / "cut.blf", tmp_path / "can.blf")
        assert not (tmp_path / "can.blf").exists()
        return
    result = import_can_log(tmp_path / "cut.blf", tmp_path / "can.blf")
    assert result.count < 2 or cut <= 80  # small cuts only lose padding
    assert result.problems.counts["can_log_truncated"] >= 1
    assert len(list(read_blf(tmp_path / "can.blf"))) == result.count


def test_writer_flushes_so_an_unclosed_file_is_readable(tmp_path):
    # flush interval 0: every message is on disk at once, as after a crash with no close()
    w = CanLogWriter(tmp_path / "live.blf", flush_interval_s=0.0)
    for i in range(50):
        w.write(can.Message(timestamp=1.7e9 + i, arbitration_id=0x21, data=[i]))
    shutil.copy(tmp_path / "live.blf", tmp_path / "snapshot.blf")
    back = list(read_blf(tmp_path / "snapshot.blf"))
    assert len(back) == 50
    # absolute timestamps survive although stop() never rewrote the header
    assert [m.timestamp for m in back] == pytest.approx([1.7e9 + i for i in range(50)], abs=1e-3)
    w.close()


def _stop_when_logged(cap: BusReader, n: int, timeout_s: float, *buses: can.BusABC) -> None:
    """Wait until ``cap`` has read ``n`` messages (at most ``timeout_s``), then stop it,
    close its log and shut the buses down."""
    deadline = time.monotonic() + timeout_s
    while cap.count < n and time.monotonic() < deadline:
        time.sleep(0.01)
    cap.stop()
    cap.writer.close()
    for bus in buses:
        bus.shutdown()


def test_capture_from_a_virtual_bus(tmp_path):
    rx = open_bus("virtual:kerchief_test_capture")
    tx = can.Bus(interface="virtual", channel="kerchief_test_capture")
    cap = BusReader(rx, CanLogWriter(tmp_path / "cap.blf")).start()
    for i in range(20):
        tx.send(can.Message(arbitration_id=0x100 + i, data=[i]))
    _stop_when_logged(cap, 20, 2.0, tx, rx)
    assert [m.arbitration_id for m in read_blf(tmp_path / "cap.blf")] == [
        0x100 + i for i in range(20)
    ]


def test_a_batching_reader_hands_over_every_message_in_order_in_few_calls(tmp_path):
    """A virtual bus: 200 messages sent at once reach ``on_batch`` and the log in order,
    in batches (not one call per message), each at most ``max_batch`` long."""
    rx = open_bus("virtual:kerchief_test_batches")
    tx = can.Bus(interface="virtual", channel="kerchief_test_batches")
    batches: list[list[int]] = []
    cap = BusReader(rx, CanLogWriter(tmp_path / "cap.blf"), batch_s=0.05, max_batch=64,
                    on_batch=lambda msgs: batches.append([m.arbitration_id for m in msgs]))  # fmt: skip
    cap.start()
    for i in range(200):
        tx.send(can.Message(arbitration_id=0x100 + i, data=[i % 256]))
    _stop_when_logged(cap, 200, 5.0, tx, rx)
    sent = [0x100 + i for i in range(200)]
    assert [i for b in batches for i in b] == sent
    assert [m.arbitration_id for m in read_blf(tmp_path / "cap.blf")] == sent
    assert len(batches) < 50 and max(len(b) for b in batches) <= 64


def test_bad_interface_strings():
    assert parse_interface("udp_multicast:ff15:7079::1") == ("udp_multicast", "ff15:7079::1")
    with pytest.raises(ConfigError, match="INTERFACE:CHANNEL"):
        parse_interface("can0")
    with pytest.raises(ConfigError, match="unknown python-can interface"):
        parse_interface("nosuchbus:0")


def test_missing_and_unknown_logs(tmp_path):
    with pytest.raises(DataError, match="not found"):
        import_can_log(tmp_path / "nope.asc", tmp_path / "can.blf")
    (tmp_path / "x.xyz").write_text("hello")
    with pytest.raises(DataError, match="unsupported"):
        import_can_log(tmp_path / "x.xyz", tmp_path / "can.blf")


def test_channel_names_blf_cannot_store_are_replaced(tmp_path):
    w = CanLogWriter(tmp_path / "ch.blf")
    w.write(can.Message(timestamp=1.0, arbitration_id=1, channel="kerchief-9f3a7712345678"))
    w.write(can.Message(timestamp=2.0, arbitration_id=2, channel="can3"))
    w.close()
    back = list(read_blf(tmp_path / "ch.blf"))
    assert [m.arbitration_id for m in back] == [1, 2]
    assert back[1].channel == 3
