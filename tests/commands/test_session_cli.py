import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kerchief.capture.can_log_read import read_blf
from kerchief.capture.manifest import SessionManifest, default_camera
from kerchief.capture.session_writer import SessionWriter
from kerchief.cli import main
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from kerchief.twin.truth import read_truth

DATA = Path(__file__).parents[1] / "data" / "can"


def _cli_json(capsys, *argv) -> tuple[int, dict | str]:
    rc = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else err)


@pytest.fixture(scope="module")
def small_twin(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "twin"
    cfg = TwinConfig(camera=TwinCamera(width=80, height=60))
    record_twin_session(out, "accel", duration_s=1.0, seed=2, config=cfg)
    return out


def test_info_json_has_every_field(small_twin, capsys):
    rc, info = _cli_json(capsys, "info", str(small_twin))
    assert rc == 0
    for key in ("frames", "duration_s", "fps", "can_messages", "can_unknown", "clock",
                "dropped_frames", "problems"):  # fmt: skip
        assert key in info
    truth = read_truth(small_twin)
    assert info["frames"] == int(truth.delivered.sum())
    assert info["can_messages"] == len(list(read_blf(small_twin / "can.blf")))
    assert info["can_unknown"] == 0
    assert set(info["clock"]) >= {"offset_ms", "drift_ppm", "residual_ms"}
    assert info["problems"] == []


def test_info_reports_a_corrupt_frame_and_a_cut_index(small_twin, tmp_path, capsys):
    import shutil

    s = tmp_path / "damaged"
    shutil.copytree(small_twin, s)
    victim = sorted((s / "frames" / "000000").glob("*_color.jpg"))[3]
    victim.write_bytes(victim.read_bytes()[:50])
    idx = s / "frames.csv"
    idx.write_text(idx.read_text()[:-7])
    rc, info = _cli_json(capsys, "info", str(s))
    assert rc == 0
    truth = read_truth(small_twin)
    assert info["frames"] == int(truth.delivered.sum()) - 2
    kinds = " ".join(info["problems"])
    assert "corrupt_frame: 1 total" in kinds and "truncated_index: 1 total" in kinds


def test_info_on_a_manifest_with_a_wrong_field(small_twin, tmp_path, capsys):
    import shutil

    s = tmp_path / "badmanifest"
    shutil.copytree(small_twin, s)
    m = json.loads((s / "session.json").read_text())
    m["camera"]["fps"] = "thirty"
    (s / "session.json").write_text(json.dumps(m))
    rc, err = _cli_json(capsys, "info", str(s))
    assert rc == 2
    assert "camera.fps" in err and "session.json" in err and err.count("\n") == 1


def test_import_can_attaches_logs_and_flags_truncation(tmp_path, capsys):
    m = SessionManifest(camera=default_camera(16, 12, color_format="png"))
    with SessionWriter(tmp_path / "s", m, with_can=False) as w:
        w.write_frame(np.zeros((12, 16, 3), np.uint8), np.zeros((12, 16), np.uint16), 1)
    rc, out = _cli_json(capsys, "import", "can", str(tmp_path / "s"), str(DATA / "logfile.asc"))
    assert rc == 0 and out["can_messages"] == 20 and not out["problems"]
    rc, info = _cli_json(capsys, "info", str(tmp_path / "s"))
    assert info["can_messages"] == 20
    assert info["can_unknown"] == 20  # none of Vector's example ids is a wrist frame
    cut = tmp_path / "cut.blf"
    data = (DATA / "test_CanFdMessage.blf").read_bytes()
    cut.write_bytes(data[: len(data) - 40])
    before = (tmp_path / "s" / "can.blf").read_bytes()
    rc, err = _cli_json(capsys, "import", "can", str(tmp_path / "s"), str(cut))
    assert rc == 2 and "--replace" in err and err.count("\n") == 1  # damaged: the good log stays
    assert (tmp_path / "s" / "can.blf").read_bytes() == before
    rc, out = _cli_json(capsys, "import", "can", str(tmp_path / "s"), str(cut), "--replace")
    assert rc == 0
    assert out["replaced_existing_log"] is True
    assert out["can_messages"] < 2 or out["problems"]


def test_import_folder_and_errors(tmp_path, capsys):
    import cv2

    src = tmp_path / "tum"
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir()
    for i in range(3):
        t = f"100.{i * 33333:06d}"
        cv2.imwrite(str(src / "rgb" / f"{t}.png"), np.full((12, 16, 3), i, np.uint8))
        cv2.imwrite(str(src / "depth" / f"{t}.png"), np.full((12, 16), 5000 + i, np.uint16))
    rc, out = _cli_json(capsys, "import", "folder", str(src), "--out", str(tmp_path / "s"))
    assert rc == 0 and out["frames"] == 3
    rc, info = _cli_json(capsys, "info", str(tmp_path / "s"))
    assert info["frames"] == 3 and info["can_messages"] == 0
    rc, err = _cli_json(capsys, "import", "folder", str(src), "--out", str(tmp_path / "s"))
    assert rc == 2 and "already holds a session" in err
    rc, err = _cli_json(capsys, "record", "--camera", "webcam", "--out", str(tmp_path / "x"))
    assert rc == 2 and "--camera" in err
    rc, err = _cli_json(capsys, "record", "--camera", "sim", "--can", "socketcan:can0",
                        "--out", str(tmp_path / "x"))  # fmt: skip
    assert rc == 2 and "go together" in err


def _orphans(marker: str) -> list[int]:
    """Processes whose command line names ``marker`` (the killed recorder's forked child)."""
    found = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if marker in (p / "cmdline").read_bytes().decode(errors="ignore"):
                    found.append(int(p.name))
            except OSError:
                pass
    return found


def test_record_killed_with_sigkill_leaves_a_readable_session(tmp_path, capsys):
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "kerchief.cli", "record", "--camera", "sim", "--can", "sim",
           "--duration-s", "60", "--out", str(out), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90
        index = out / "frames.csv"
        while time.monotonic() < deadline and proc.poll() is None:
            if index.exists() and index.read_text().count("\n") > 75:  # about 2.5 s recorded
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the twin's control child process notices its parent is gone and exits
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _orphans(str(out)):
        time.sleep(0.2)
    assert not _orphans(str(out))
    rc, info = _cli_json(capsys, "info", str(out))
    assert rc == 0
    truth = read_truth(out)  # written per frame, so it shows how far the run got
    produced = truth[truth.delivered == 1]
    assert info["frames"] >= 60
    frame_period_s = 1 / 30
    assert info["frames"] >= len(produced) - 1.0 / frame_period_s  # at most ~1 s of frames lost
    last_frame_s = truth.exposure_t_ns.iloc[-1] / 1e9
    can_stamps = [m.timestamp for m in read_blf(out / "can.blf")]
    assert info["can_messages"] == len(can_stamps) > 1000
    assert can_stamps[-1] >= last_frame_s - 1.0  # at most ~1 s of CAN traffic lost


def test_record_stops_cleanly_on_ctrl_c(tmp_path):
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "kerchief.cli", "record", "--duration-s", "60", "--out",
           str(out), "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # a fresh clone compiles the twin's kernels on this first record, slowly under load
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "frames.csv").exists() and (out / "frames.csv").read_text().count("\n") > 15:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr.decode()
    result = json.loads(stdout)
    assert result["interrupted"] is True and result["frames"] >= 15
    assert b"frames " not in stderr  # --json implies --quiet: no progress line
    assert json.loads((out / "truth" / "summary.json").read_text())["interrupted"] is True
