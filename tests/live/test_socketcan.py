"""``--can socketcan:IFACE``: a real CAN log played onto a Linux vcan interface is what the
session's can.blf holds. Needs root and a kernel with the vcan module; skips with the reason
elsewhere."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

import can
import pytest

from kerchief.capture.session_reader import SessionReader
from kerchief.cli import main

IFACE = "kvcan25"
CAN_ASC = Path(__file__).resolve().parents[2] / "tests" / "data" / "can" / "logfile.asc"


def _vcan_problem() -> str | None:
    ip = shutil.which("ip")
    if ip is None:
        return "no `ip` command to create a vcan interface"
    if Path(f"/sys/class/net/{IFACE}").exists():
        return None
    made = subprocess.run(
        [ip, "link", "add", "dev", IFACE, "type", "vcan"], capture_output=True, text=True
    )
    if made.returncode != 0:
        return f"vcan unavailable here (`ip link add dev {IFACE} type vcan`: {made.stderr.strip()})"
    subprocess.run([ip, "link", "set", "up", IFACE], check=True)
    return None


@pytest.fixture
def vcan():
    reason = _vcan_problem()
    if reason:
        pytest.skip(reason)
    yield f"socketcan:{IFACE}"
    subprocess.run(["ip", "link", "delete", IFACE], capture_output=True)


def _classic_frames() -> list[can.Message]:
    """The log's classic data and remote frames (error and FD frames are not sent on vcan)."""
    with can.ASCReader(CAN_ASC) as reader:
        return [m for m in reader if not (m.is_error_frame or m.is_fd)]


def test_live_records_what_was_played_onto_vcan(tmp_path, capsys, vcan, requires_pyrealsense2):
    import numpy as np

    from kerchief.capture.manifest import default_camera
    from kerchief.sources.realsense_recording import write_software_recording

    sent = _classic_frames()
    assert len(sent) == 13

    rec = tmp_path / "live"

    def play() -> None:
        # the session's bus reader starts before its first frame: wait for that frame
        deadline = time.monotonic() + 60
        index = rec / "frames.csv"
        while time.monotonic() < deadline and not (
            index.exists() and len(index.read_text().splitlines()) > 1
        ):
            time.sleep(0.02)
        with can.Bus(interface="socketcan", channel=IFACE) as bus:
            for m in sent:
                bus.send(m)
                time.sleep(0.005)

    player = threading.Thread(target=play)
    cam = default_camera(64, 48, 30)
    frames = [(np.full((48, 64, 3), i, np.uint8), np.full((48, 64), 1000 + i, np.uint16), 1000 + i * 33.3)
              for i in range(60)]  # fmt: skip
    db3 = write_software_recording(tmp_path / "two_s.db3", frames, cam.color, 0.001, 30)
    player.start()
    argv = ["live", "--camera", "realsense", "--playback", str(db3), "--can", vcan,
            "--record", str(rec), "--save", str(tmp_path / "l.rrd"), "--no-viewer", "--json"]  # fmt: skip
    assert main(argv) == 0
    player.join()
    json.loads(capsys.readouterr().out)
    got = list(SessionReader(rec).can_messages())
    assert [
        (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data)) for m in got
    ] == [
        (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data)) for m in sent
    ]


def test_socketcan_interface_that_does_not_exist_is_one_line(
    tmp_path, capsys, requires_pyrealsense2
):
    argv = [
        "record",
        "--camera",
        "realsense",
        "--can",
        "socketcan:nosuchcan9",
        "--out",
        str(tmp_path / "s"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nosuchcan9" in err
