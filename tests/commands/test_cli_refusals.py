"""Command-level refusals and survivals from issue 15, each as the user would meet it."""

from __future__ import annotations

import json
import shutil

import pytest

from kerchief.cli import main
from session_copies import copy_session


@pytest.fixture(scope="module")
def twin(small_twin_session, tmp_path_factory):
    return copy_session(small_twin_session, tmp_path_factory.mktemp("refusals") / "twin")


def _one_line_exit_2(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("kerchief"), err
    return err


def test_a_prompt_box_outside_the_frame_is_exit_2(twin, tmp_path, capsys):
    s = tmp_path / "s"
    shutil.copytree(twin, s)
    err = _one_line_exit_2(capsys, ["process", str(s), "--prompt-box", "700,500,800,600"])
    assert "outside the 160x120 frame" in err
    assert not (s / "derived" / "summary.json").exists()


def test_record_never_writes_over_what_is_not_a_session(tmp_path, capsys):
    argv = ["record", "--camera", "sim", "--can", "sim", "--duration-s", "1", "--quiet"]
    err = _one_line_exit_2(capsys, [*argv, "--out", "/dev/null"])
    assert "not a folder" in err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    err = _one_line_exit_2(capsys, [*argv, "--out", str(mine)])
    assert "not empty and not a session folder" in err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("content", [b"", b"LOGG", b"\x8b" * 999])
def test_an_empty_or_random_can_log_is_a_named_problem_not_a_crash(twin, tmp_path, capsys, content):
    s = tmp_path / "s"
    shutil.copytree(twin, s)
    (s / "can.blf").write_bytes(content)  # e.g. what a kill -9 of an old recorder left
    assert main(["info", str(s), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["can_messages"] == 0
    assert any("can_log_unreadable" in p for p in info["problems"]), info["problems"]
    assert main(["process", str(s), "--json", "--no-report"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames_used"] > 0 and summary["tracking_rmse_mm"] is None
    assert any("can_log_unreadable" in p for p in summary["problems"])


def test_can_timestamps_going_backwards_are_sorted_and_reported_by_process(twin, tmp_path, capsys):
    import can

    from kerchief.capture.can_io import CanLogWriter
    from kerchief.capture.can_log_read import read_blf

    s = tmp_path / "s"
    shutil.copytree(twin, s)
    msgs = list(read_blf(s / "can.blf"))
    for i in range(0, len(msgs) - 10, len(msgs) // 8):
        msgs[i], msgs[i + 5] = msgs[i + 5], msgs[i]  # a few messages out of time order
    # (the first one too: BLF stores times after the first message's, so the writer clamps
    # the earlier ones onto it, and equal reference times used to stop the simulator)
    (s / "can.blf").unlink()
    with CanLogWriter(s / "can.blf") as w:
        for m in msgs:
            w.write(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                is_extended_id=m.is_extended_id, data=m.data))  # fmt: skip
    assert main(["process", str(s), "--json", "--no-report"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert any("can_time_backwards" in p for p in summary["problems"])
    assert summary["tracking_rmse_mm"] is not None


def test_a_negative_seed_is_exit_2_for_process(twin, capsys):
    err = _one_line_exit_2(capsys, ["process", str(twin), "--seed", "-1"])
    assert "--seed" in err


@pytest.mark.parametrize("name", ["frames.csv", "session.json", "can.blf"])
def test_inputs_linked_to_dev_zero_end_at_once(twin, tmp_path, name):
    import subprocess
    import sys

    s = tmp_path / "s"
    shutil.copytree(twin, s)
    (s / name).unlink()
    (s / name).symlink_to("/dev/zero")  # an unbounded read would never end
    table = str(tmp_path / "table")  # not the working directory
    for argv in (["info", str(s)], ["process", str(s), "--no-report"],
                 ["batch", str(s), "--table", table]):  # fmt: skip
        done = subprocess.run([sys.executable, "-m", "kerchief.cli", *argv, "--json"],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        lines = done.stderr.strip().splitlines()
        assert done.returncode in (0, 1, 2) and "Traceback" not in done.stderr, done.stderr
        if done.returncode == 2:
            assert len(lines) == 1, done.stderr
