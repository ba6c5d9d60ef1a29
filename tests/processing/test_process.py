"""The main job on a twin session, checked against the twin's own ground truth."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from kerchief.cli import main
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.wrist_log import decode_wrist_log_file
from kerchief.metrics.series import detect_steady_state
from kerchief.metrics.tracking import rmse_euclidean
from kerchief.processing.process import (
    STEADY_MIN_DURATION_S,
    STEADY_TOLERANCE,
    STEADY_WINDOW_S,
    process_session,
)
from kerchief.twin.run import record_twin_session
from kerchief.twin.truth import read_truth
from kerchief.types import METRICS_COLUMNS


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    session = tmp_path_factory.mktemp("pipeline") / "twin"
    record_twin_session(session, "accel", duration_s=9.0, seed=3)
    summary = process_session(session)
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet")
    truth = read_truth(session)
    truth = truth[truth["delivered"] == 1].set_index("index")
    return session, summary, metrics, truth


def test_outputs_exist_and_table_has_the_documented_columns(processed):
    session, summary, metrics, _ = processed
    derived = session / "derived"
    for name in ("metrics.parquet", "summary.json", "report/report.html", "report/unfolding.png"):
        assert (derived / name).is_file(), name
    assert tuple(metrics.columns) == METRICS_COLUMNS
    assert len(metrics) == summary["frames"]
    assert json.loads((derived / "summary.json").read_text())["frames"] == summary["frames"]
    assert not list(derived.rglob(".*.tmp*"))


def test_steady_mean_and_cv_match_truth(processed):
    _, summary, metrics, truth = processed
    t = metrics["t_ns"].to_numpy()
    true_unfolding = truth.loc[metrics["frame_index"], "unfolding"].to_numpy()
    steady = detect_steady_state(
        t, true_unfolding, STEADY_WINDOW_S, STEADY_TOLERANCE, STEADY_MIN_DURATION_S
    )
    assert steady.found and summary["unfolding_steady_mean"] is not None
    assert summary["unfolding_steady_mean"] == pytest.approx(steady.mean, abs=0.02)
    assert abs(summary["unfolding_cv"] - steady.cv) < 0.005


def test_tracking_rmse_matches_truth(processed):
    """The truth-computed RMSE: commanded fingertip vs the twin's true fingertip at exposure."""
    session, summary, _, truth = processed
    ref = decode_wrist_log_file(session / "can.blf").reference  # the controller's own frames
    t_exp = truth["exposure_t_ns"].to_numpy()
    rel = (ref["t_ns"] - ref["t_ns"][0]).astype(float), (t_exp - ref["t_ns"][0]).astype(float)
    cmd_alpha = np.interp(rel[1], rel[0], np.unwrap(ref["cmd_alpha"]))
    cmd_beta = np.interp(rel[1], rel[0], ref["cmd_beta"])
    ok = (t_exp >= ref["t_ns"][0]) & (t_exp <= ref["t_ns"][-1])
    cmd = fingertip_position_m(cmd_alpha[ok], cmd_beta[ok])
    real = fingertip_position_m(truth["alpha_rad"].to_numpy()[ok], truth["beta_rad"].to_numpy()[ok])
    truth_rmse_mm = 1e3 * rmse_euclidean(cmd, real)
    # the bus stamps an encoder frame on arrival, a bus delay (WristDynamics.can_latency_ms
    # + jitter) after its sample: against the interpolated reference that moves the
    # measured RMSE by ~15 % of the truth's at the twin's default hardware
    assert summary["tracking_rmse_mm"] == pytest.approx(truth_rmse_mm, rel=0.20)
    assert 0.9 < summary["tracking_r2"] <= 1.0


def test_frame_times_recover_exposure_times(processed):
    _, _, metrics, truth = processed
    err_ms = (metrics["t_ns"].to_numpy() - truth.loc[metrics["frame_index"], "exposure_t_ns"]) / 1e6
    assert np.max(np.abs(err_ms)) < 1.0


def test_simulator_prediction_is_aligned_and_compared(processed):
    _, summary, metrics, truth = processed
    assert metrics["sim_unfolding"].notna().mean() > 0.9
    sim = summary["sim"]
    assert len(sim["ensemble_final_unfolding"]) == len(sim["ensemble_seeds"])
    cmp = summary["comparison"]
    both = metrics["sim_unfolding"].notna()
    diff = metrics.loc[both, "unfolding"] - metrics.loc[both, "sim_unfolding"]
    assert cmp["unfolding_rmse"] == pytest.approx(float(np.sqrt(np.mean(diff**2))))
    assert -1.0 <= cmp["correlation"] <= 1.0


def test_process_cli_json_and_bad_input(processed, tmp_path, capsys):
    session = processed[0]
    assert main(["process", str(session), "--json", "--no-report", "--no-sim"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("frames", "frames_used", "unfolding_steady_mean", "unfolding_cv", "t90_s",
                "tracking_rmse_mm", "tracking_r2", "sim", "comparison"):  # fmt: skip
        assert key in out
    assert (out["t90_s"] is None) == (out["t90_reason"] is not None)
    assert main(["process", str(tmp_path / "missing")]) == 2
    assert "no such session folder" in capsys.readouterr().err
    assert main(["process", str(session), "--prompt-box", "1,2,3"]) == 2
    assert "--prompt-box" in capsys.readouterr().err


def test_t90_not_held_for_the_minimum_hold_is_null_with_the_reason(processed, capsys):
    session = processed[0]
    args = ["process", str(session), "--json", "--no-report", "--no-sim"]
    assert main([*args, "--t90-min-hold-s", "0"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["t90_s"] is not None, first["t90_reason"]
    # a hold longer than the recording: the same crossing is censored, and says when it was
    assert main([*args, "--t90-min-hold-s", "1000"]) == 0
    late = json.loads(capsys.readouterr().out)
    assert late["t90_s"] is None and late["t90_min_hold_s"] == 1000.0
    assert f"at {first['t90_s']:.2f} s" in late["t90_reason"]
    assert main([*args, "--t90-min-hold-s", "-1"]) == 2
    assert "--t90-min-hold-s" in capsys.readouterr().err


def test_damaged_session_is_processed_with_counted_skips(processed, tmp_path):
    """A corrupt frame file, a truncated last index row and a CAN frame of unknown id:
    each is skipped and named in the summary, and every other frame is still measured."""
    import shutil

    import can

    session = tmp_path / "damaged"
    shutil.copytree(processed[0], session, ignore=shutil.ignore_patterns("derived"))
    lines = (session / "frames.csv").read_text().splitlines(keepends=True)
    victim = lines[10].split(",")[3]  # colour file of the 10th frame
    (session / victim).write_bytes(b"\xff\xd8 not a jpeg")
    (session / "frames.csv").write_text("".join(lines[:-1]) + lines[-1].rstrip("\n")[:-5])
    with can.LogReader(str(session / "can.blf")) as r:
        msgs = list(r)
    with can.Logger(str(session / "can.blf")) as log:  # a stranger on the bus first
        log(can.Message(timestamp=msgs[0].timestamp, arbitration_id=0x7FF, data=b"\x01\x02"))
        for m in msgs:
            log(m)
    summary = process_session(session, write_report=False, simulate=False)
    problems = " ".join(summary["problems"])
    assert "corrupt_frame: 1 total" in problems and "truncated_index: 1 total" in problems
    assert "unknown ids" in problems
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet")
    n_rows = len(lines) - 1  # header
    assert summary["frames"] == n_rows - 1  # the truncated row is not a frame
    assert len(metrics) == n_rows - 2  # ... and the corrupt one is skipped
    assert summary["unfolding_steady_mean"] is not None
