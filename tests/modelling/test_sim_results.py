"""The simulator's defaults reproduce DESIGN.md's reference results; commands and pipelines."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from kerchief.cli import main
from kerchief.control.strategies import make_strategy
from kerchief.modelling.runs import analyse_strategy, sweep
from kerchief.sim import SimParams, rollout
from kerchief.stage.simulate import simulate_recorded


@pytest.fixture(scope="module")
def ramp():
    return analyse_strategy("accel", SimParams(), duration_s=20.0)


def test_ramp_unfolds_onto_a_stable_periodic_orbit(ramp):
    assert ramp["final_unfolding"] > 0.9
    assert ramp["periodic"] and ramp["newton_residual"] < 1e-8
    assert 0.5 < ramp["floquet_max_abs"] < 1.0
    assert ramp["t90_s"] is not None and ramp["t_steady_s"] is not None


def test_periodic_injection_ends_clearly_lower(ramp):
    inject = analyse_strategy("inject", SimParams(), duration_s=20.0)
    assert inject["final_unfolding"] < ramp["final_unfolding"] - 0.3
    assert inject["t90_s"] is None


def test_halving_the_substep_keeps_the_result():
    s = make_strategy("accel")
    p = SimParams()
    a = rollout(p, s, 10.0, record_hz=30).final_unfolding
    b = rollout(p.with_(substep_s=p.substep_s / 2), s, 10.0, record_hz=30).final_unfolding
    assert abs(a - b) < 0.02


def test_simulate_recorded_commands_aligns_to_frames():
    s = make_strategy("accel")
    t_ns = np.arange(0, 6_000_000_001, 2_000_000, dtype=np.int64) + 10**15
    xy = s.contact_xy_m((t_ns - t_ns[0]) * 1e-9)
    frames = t_ns[0] + np.arange(0, 5_000_000_001, 33_333_333)
    out = simulate_recorded(t_ns, xy, frames, params=SimParams(settle_s=0.5))
    assert out["frame_unfolding"].shape == frames.shape
    assert out["frame_unfolding"][-1] > 0.8


def test_sweep_writes_a_table(tmp_path):
    out = sweep({"bending_springs": ["on", "off"]}, duration_s=8.0, floquet=False,
                params=SimParams(settle_s=0.5), out=tmp_path / "t.csv", progress=False)  # fmt: skip
    df = pd.read_csv(out["out"])
    assert list(df["bending_springs"]) == ["on", "off"] and df["final_unfolding"].notna().all()


def test_cli_run_json(tmp_path, capsys):
    code = main(["sim", "run", "--strategy", "throw", "--duration-s", "2", "--json",
                 "--sim-param", "settle_s=0.5", "--out", str(tmp_path / "traj.parquet")])  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"final_unfolding", "t90_s", "t_steady_s"}
    df = pd.read_parquet(tmp_path / "traj.parquet")
    assert {"t_s", "unfolding", "p7_z_m", "contact_x_m"} <= set(df.columns)


@pytest.mark.parametrize(
    ("argv", "word"),
    [
        (["sim", "run", "--sim-param", "k_tension_n_m=-1"], "k_tension_n_m"),
        (["sim", "run", "--sim-param", "substep_s=0.01"], "stable bound"),
        (["sim", "run", "--sim-param", "oops"], "NAME=VALUE"),
        (["sim", "run", "--strategy-param", "tk_s=0"], "tk_s"),
        (["sim", "run", "--duration-s", "0"], "duration"),
        (["sim", "sweep", "--grid", "nope=1,2"], "nope"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(argv, word, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and len(err.splitlines()) == 1
