import json

import can
import pytest

from kerchief.cli import main


def run_json(capsys, *argv):
    assert main(list(argv) + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_design(capsys):
    out = run_json(capsys, "wrist", "design", "--ho-mm", "8", "--wc-mm", "35", "--hc-mm", "47")
    assert out["psi_deg"][0] == 0 and out["psi_deg"][-1] == pytest.approx(45)
    assert out["r_mm"][0] == pytest.approx(31.5) and out["r_mm"][-1] == pytest.approx(
        32.2, abs=0.05
    )
    assert out["max_deviation_mm"] < 1


def test_fk_and_tendons(capsys):
    out = run_json(capsys, "wrist", "fk", "--alpha-deg", "0", "--beta-deg", "0", "--d-mm", "63")
    assert out["H"] == [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 63], [0, 0, 0, 1]]
    fwd = run_json(
        capsys, "wrist", "tendons", "--alpha-deg", "45", "--beta-deg", "30", "--w-mm", "35"
    )
    assert fwd["l_r_mm"] == pytest.approx(0, abs=1e-12) and fwd["l_p_mm"] == pytest.approx(17.5)
    inv = run_json(capsys, "wrist", "tendons", "--l-r-mm", "0", "--l-p-mm", "17.5", "--w-mm", "35")
    assert inv == pytest.approx({"alpha_deg": 45.0, "beta_deg": 30.0})


def test_run_logs_blf(capsys, tmp_path):
    log = tmp_path / "out.blf"
    out = run_json(
        capsys,
        "wrist",
        "run",
        "--strategy",
        "axis-sweep",
        "--duration-s",
        "0.5",
        "--bus",
        "virtual",
        "--log",
        str(log),
    )
    for key in ("commands_sent", "encoder_frames", "clamped", "tracking_rmse_mm", "tracking_r2"):
        assert key in out
    with can.BLFReader(log) as reader:
        assert sum(1 for _ in reader) == out["decode"]["frames"]


@pytest.mark.parametrize(
    "argv,match",
    [
        (["wrist", "run", "--strategy", "spin"], "invalid choice"),
        (["wrist", "run", "--strategy-param", "tk_s=-1"], "tk_s"),
        (["wrist", "run", "--strategy-param", "oops"], "NAME=VALUE"),
        (["wrist", "run", "--motor-nodes", "1"], "motor-nodes"),
        (["wrist", "run", "--duration-s", "0"], "--duration-s"),
        (["wrist", "tendons", "--alpha-deg", "1"], "both --alpha-deg and --beta-deg"),
        (["wrist", "tendons"], "give either"),
        (["wrist", "tendons", "--l-r-mm", "40", "--l-p-mm", "1"], "tunnel width"),
        (["wrist", "design", "--wc-mm", "-3"], "--wc-mm"),
        (["wrist", "fk", "--alpha-deg", "1", "--beta-deg", "1", "--d-mm", "0"], "d-mm"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and match in err
