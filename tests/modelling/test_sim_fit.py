"""`kerchief sim fit` on the synthetic twin: sessions recorded with a cloth that is not the
reference scene (gamma = 2/s, k_c = 20 N/m), processed like any session; the fit must find
that cloth again from the measured unfolding. Kept short (3 sessions of 2.5 s at 320x240,
4-member ensemble, 16 bootstrap replicates); the long version is bench/bench_sim_fit.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kerchief.cli import main
from kerchief.errors import ConfigError
from kerchief.modelling.fit import Problem, load_fit_session, parse_param_specs
from kerchief.modelling.fit_search import best_gain, session_mse
from kerchief.processing.process import process_session
from kerchief.sim import SimParams
from kerchief.stage.sim_model import sim_model
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import TwinRun, record_twin_session

TRUE = {"gamma_per_s": 2.0, "k_compression_n_m": 20.0}
VARIANTS = [{}, {"tk_s": 3.0, "vt_rev_s": 3.0}, {"rt_m": 0.04, "tk_s": 1.5}]  # accel ramps


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("fit")
    cfg = TwinConfig(camera=TwinCamera(width=320, height=240))
    dirs = []
    for k, variant in enumerate(VARIANTS):
        out = root / f"s{k}"
        record_twin_session(out, "accel", duration_s=2.5, seed=k, config=cfg,
                            sim_params=SimParams(**TRUE), strategy_params=variant)  # fmt: skip
        process_session(out, write_report=False)
        dirs.append(str(out))
    return dirs


@pytest.fixture(scope="module")
def fitted(sessions, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit-out")
    # the defaults: measured drive (the twin logs encoders), the gain as a nuisance parameter
    argv = ["sim", "fit", *sessions, "--fit-param", "gamma_per_s,k_compression_n_m", "--out",
            str(out), "--ensemble", "4", "--bootstrap", "16", "--generations", "20",
            "--json"]  # fmt: skip
    return argv, out


def test_fit_recovers_the_twin_cloth(fitted, capsys):
    argv, out = fitted
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    on_disk = json.loads((out / "fit.json").read_text())
    assert on_disk["params"] == result["params"]
    for name, truth in TRUE.items():
        p = result["params"][name]
        assert abs(p["value"] / truth - 1) < 0.10, (name, p)
        assert p["interval"][0] <= truth <= p["interval"][1], (name, p)
    assert result["objective_before"] >= 2.0 * result["objective_after"]
    assert len(result["sessions"]) == 3
    # fit.json says what was fitted: drive, nuisance gain, identifiability, version
    assert result["drive"] == "measured" and result["drive_requested"] == "auto"
    assert all(s["drive"] == "measured" for s in result["sessions"])
    gain = result["nuisance"]["measurement_gain"]
    assert gain == result["measurement_gain"] and abs(gain["value"] - 1.0) < 0.05
    assert set(result["identifiability"]) == set(TRUE)
    assert all(p["resamples"] == 16 for p in result["params"].values())
    assert result["kerchief_version"]
    assert all(s["rmse_after"] < s["rmse_before"] for s in result["sessions"])
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3  # one figure per session
    assert "16 (" in html and "joint bootstrap" in html  # the resamples behind each interval

    # process --sim-params: the session compared against the fitted model, and it says so
    model = sim_model(out / "fit.json")
    summary = process_session(result["sessions"][0]["session"], write_report=False,
                              sim_params=str(out / "fit.json"))  # fmt: skip
    assert summary["sim"]["model"] == model
    assert model["params"]["gamma_per_s"] == result["params"]["gamma_per_s"]["value"]


def test_a_parameter_the_unfolding_barely_sees_leaves_the_truth_inside(sessions, tmp_path, capsys):
    """gamma + k_s: k_s barely moves the unfolding; no interval may exclude the truth
    (gamma 2, k_s the default), and the profile says how little k_s is seen."""
    truth = {"gamma_per_s": 2.0, "k_tension_n_m": SimParams().k_tension_n_m}
    argv = ["sim", "fit", *sessions, "--fit-param", "gamma_per_s,k_tension_n_m", "--out",
            str(tmp_path), "--ensemble", "4", "--bootstrap", "16", "--generations", "12",
            "--sim-param", "k_compression_n_m=20", "--json"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    for name, value in truth.items():
        p = result["params"][name]
        assert p["interval"][0] <= value <= p["interval"][1], (name, p)
    assert abs(result["params"]["gamma_per_s"]["value"] / 2.0 - 1) < 0.10
    ks = result["identifiability"]["k_tension_n_m"]
    assert len(ks["profile_rmse"]) == 7
    # k_s moves the unfolding far less over its whole range than gamma does over its own
    assert ks["profile_rmse_rise"] < result["identifiability"]["gamma_per_s"]["profile_rmse_rise"]


def test_identifiability_names_each_sign():
    from kerchief.modelling.fit_checks import identifiability

    specs = parse_param_specs("gamma_per_s=0.5:4,k_tension_n_m=200:3000")
    value = np.array([2.0, 900.0])
    rng = np.random.default_rng(1)
    g = 2.0 + 0.1 * rng.standard_normal(20)
    boots = np.stack([g, 900.0 + 10 * rng.standard_normal(20)], axis=1)
    steep = np.array([0.30, 0.15, 0.06, 0.05, 0.07, 0.12, 0.2])
    flat = np.full(7, 0.05) + 0.0003 * np.arange(7)  # 3.6 % rise over the whole range
    ok = identifiability(specs, value, [(1.8, 2.2), (880.0, 920.0)], boots,
                         np.stack([steep, steep]), 0.05)  # fmt: skip
    assert ok["gamma_per_s"]["identified"] and ok["k_tension_n_m"]["identified"]
    out = identifiability(specs, value, [(1.8, 2.2), (880.0, 920.0)], boots,
                          np.stack([steep, flat]), 0.05)  # fmt: skip
    assert out["k_tension_n_m"]["reasons"] == ["flat_profile"]
    out = identifiability(specs, value, [(1.8, 4.0), (880.0, 920.0)], boots,
                          np.stack([steep, steep]), 0.05)  # fmt: skip
    assert out["gamma_per_s"]["reasons"] == ["at_bound"]
    tied = np.stack([g, 900.0 + 400 * (g - 2.0)], axis=1)  # k_s follows gamma
    out = identifiability(specs, value, [(1.8, 2.2), (880.0, 920.0)], tied,
                          np.stack([steep, steep]), 0.05)  # fmt: skip
    assert out["gamma_per_s"]["reasons"] == ["correlated with k_tension_n_m"]
    assert not out["k_tension_n_m"]["identified"]
    # three resamples of three sessions: two distinct replicates bound nothing, and two
    # points always correlate perfectly
    out = identifiability(specs, value, [(1.8, 2.2), (880.0, 920.0)], tied[[0, 1, 0]],
                          np.stack([steep, steep]), 0.05)  # fmt: skip
    assert out["gamma_per_s"]["reasons"] == ["few_resamples"]
    assert out["gamma_per_s"]["correlation"] == {}
    out = identifiability(specs, value, [(1.8, 2.2), (880.0, 920.0)], tied[[0, 1, 0]],
                          np.stack([steep, steep]), 0.05, distinct_resamples=8)  # fmt: skip
    assert out["gamma_per_s"]["identified"]  # 8 resamples, 2 values: no correlation read


def test_process_records_which_model_ran(sessions, tmp_path):
    fit = {"params": {"gamma_per_s": {"value": 2.0}}, "fixed": {"k_compression_n_m": 20.0}}
    ref = process_session(sessions[1], write_report=False)
    fitted = process_session(sessions[1], write_report=False, sim_params=fit)
    assert ref["sim"]["model"] == {"source": "reference scene", "params": {}}
    assert fitted["sim"]["model"]["params"] == TRUE
    # the true cloth predicts the measurement better than the reference scene does
    assert fitted["comparison"]["unfolding_rmse"] < ref["comparison"]["unfolding_rmse"]
    with pytest.raises(ConfigError, match="no_such"):
        process_session(sessions[1], sim_params={"params": {"no_such": 1.0}})


def test_holdout_scores_unseen_sessions(sessions, tmp_path, capsys):
    argv = ["sim", "fit", *sessions, "--fit-param", "gamma_per_s=0.5:4", "--out", str(tmp_path),
            "--ensemble", "2", "--bootstrap", "0", "--generations", "3", "--holdout", "1",
            "--json"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert [s["role"] for s in result["sessions"]] == ["fit", "fit", "holdout"]
    h = result["holdout"]
    assert h["sessions"] == 1
    assert h["rmse_after"] == pytest.approx(result["sessions"][2]["rmse_after"])


def test_a_generation_in_one_batch_equals_one_candidate_at_a_time(sessions):
    """What makes --executor ray (one task per candidate) give the local results."""
    fs = tuple(load_fit_session(d, "measured") for d in sessions[:2])
    prob = Problem(fs, tuple(parse_param_specs("gamma_per_s,k_tension_n_m")), ensemble=2)
    cands = [np.array([1.5, 800.0]), np.array([2.5, 1200.0]), np.array([1.0, 9e9])]
    together = prob.session_stats_many(cands)
    for c, stats in zip(cands, together, strict=True):
        np.testing.assert_array_equal(prob.session_stats(c), stats)
    assert np.isnan(together[2]).all()  # k_s = 9e9 N/m is refused (unstable), not simulated


def test_gain_and_errors_are_least_squares():
    rng = np.random.default_rng(0)
    p = [rng.uniform(0.2, 1.0, 50), rng.uniform(0.2, 1.0, 80)]
    m = [1.07 * p[0], 1.07 * p[1] + 0.01 * rng.standard_normal(80)]
    stats = np.array([[(len(a), a @ a, a @ b, b @ b) for a, b in zip(m, p, strict=True)]])
    g = best_gain(stats, np.ones(2))
    assert g[0] == pytest.approx(1.07, abs=2e-3)
    direct = [np.mean((a - g[0] * b) ** 2) for a, b in zip(m, p, strict=True)]
    np.testing.assert_allclose(session_mse(stats, g)[0], direct, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("no_such", "no_such"),
        ("bending_springs", "not a number"),
        ("gamma_per_s=3:1", "LO must be below HI"),
        ("gamma_per_s=a:b", "LO:HI"),
        ("k_tension_n_m=100:90000", "refused"),
        ("gamma_per_s,gamma_per_s", "twice"),
    ],
)
def test_bad_param_specs_are_refused_by_name(text, word):
    with pytest.raises(ConfigError, match=word):
        parse_param_specs(text)


def test_record_keeps_the_twin_cloth_in_the_manifest():
    run = TwinRun("accel", 1.0, sim_params=SimParams(gamma_per_s=2.0, k_tension_n_m=500.0))
    assert run.manifest().extra["twin"]["sim_params"] == {
        "gamma_per_s": 2.0,
        "k_tension_n_m": 500.0,
    }
    assert TwinRun("accel", 1.0).manifest().extra["twin"]["sim_params"] == {}


def test_ray_executor_gives_the_local_fit(sessions, tmp_path, capsys):
    pytest.importorskip("ray")
    results = []
    for executor in ("local", "ray"):
        argv = ["sim", "fit", *sessions[:2], "--fit-param", "gamma_per_s", "--out",
                str(tmp_path / executor), "--ensemble", "2", "--bootstrap", "1",
                "--generations", "2", "--executor", executor, "--json"]  # fmt: skip
        assert main(argv) == 0
        results.append(json.loads(capsys.readouterr().out))
    for key in ("params", "objective_before", "objective_after", "sessions"):
        assert results[0][key] == results[1][key]


@pytest.mark.parametrize(
    ("extra", "word"),
    [
        (["--holdout", "1"], "holdout"),
        (["--sim-param", "gamma_per_s=2"], "both fitted"),
        (["--ensemble", "0"], "ensemble"),
    ],
)
def test_fit_cli_refuses_bad_input_in_one_line(tmp_path, capsys, extra, word):
    argv = ["sim", "fit", str(tmp_path), "--fit-param", "gamma_per_s", "--out", str(tmp_path / "o")]
    assert main(argv + extra) == 2
    assert word in capsys.readouterr().err


def test_fit_refuses_an_unprocessed_session(tmp_path, capsys):
    argv = ["sim", "fit", str(tmp_path), "--fit-param", "gamma_per_s", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert "not processed" in capsys.readouterr().err
