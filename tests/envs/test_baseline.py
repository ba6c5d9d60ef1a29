"""The scripted accelerating spin in kerchief/Spin-v0 is `kerchief record --strategy accel`:
the environment and the recorder are the same world, so their processed sessions of one
seed agree on the steady unfolding within 0.01 (and the episode is an ordinary session)."""

from __future__ import annotations

import json

import pytest

from kerchief.cli import main
from kerchief.processing.process import process_session
from kerchief.recording.record import record

SEED = 5
DURATION_S = 8.0  # the ramp settles after ~4.5 s; the steady state needs 2 s of it
SIZE = (160, 120)


def test_scripted_accel_evaluates_as_the_recorder_records(tmp_path, capsys):
    rec = tmp_path / "recorded"
    record(rec, strategy="accel", duration_s=DURATION_S, seed=SEED, twin_size=SIZE)
    recorded = process_session(rec, simulate=False, write_report=False)
    out = tmp_path / "eval"
    code = main(["eval", "--policy", "scripted:accel", "--episodes", "1", "--seed", str(SEED),
                 "--duration-s", str(DURATION_S), "--size", "160x120", "--out", str(out),
                 "--json"])  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    episode = result["episodes"][0]
    assert recorded["unfolding_steady_mean"] is not None, recorded
    assert episode["unfolding_steady_mean"] is not None, episode
    assert episode["unfolding_steady_mean"] == pytest.approx(
        recorded["unfolding_steady_mean"], abs=0.01
    )
    assert result["unfolding_steady_mean"]["mean"] == episode["unfolding_steady_mean"]
    assert result["success_rate"] == float(episode["unfolding_steady_mean"] >= 0.9)
    # t90 as process reports it: a time, or null with the reason; the group counts it
    assert (episode["t90_s"] is None) == (episode["t90_reason"] is not None), episode
    assert result["t90_s"]["n"] + result["t90_s"]["not_reached"] == 1
    # the episode is a session like the recording: same frames, CAN, manifest strategy
    manifest = json.loads((out / "episode_000/session.json").read_text())
    assert manifest["strategy"]["name"] == "scripted-accel"
    assert manifest["extra"]["seed"] == SEED
    assert (out / "evaluation.html").is_file()
    assert recorded["frames"] == pytest.approx(episode["steps"] + 1, abs=6)  # camera drops


def test_eval_refusals_are_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    cases = [
        ["--policy", "scripted:accel", "--out", str(tmp_path / "full")],
        ["--policy", str(tmp_path / "nothing"), "--out", str(tmp_path / "a")],
        ["--policy", "scripted:spiral", "--out", str(tmp_path / "b")],
        ["--policy", "scripted:accel", "--size", "10x10", "--out", str(tmp_path / "c")],
        ["--policy", "scripted:accel", "--episodes", "0", "--out", str(tmp_path / "d")],
    ]
    for argv in cases:
        assert main(["eval", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err and "\n" not in err, (argv, err)
