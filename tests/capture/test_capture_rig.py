"""The rig file: template, validation, and a rig unlike the paper's end to end on the twin.

The end-to-end test records the twin speaking a user's own CAN protocol (another DBC with
other ids and units), with another wrist geometry and cloth, and checks that ``process``
(with no flag) decodes it back to the twin's true joint angles and cloth unfolding.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kerchief.capture.rig import Rig, session_protocol
from kerchief.cli import main

DATA = Path(__file__).parents[1] / "data" / "rig"


def _cli(capsys, *argv: str) -> tuple[int, dict | None, str]:
    code = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if code == 0 and out.strip() else None), err


def test_template_is_the_default_rig_and_checks(tmp_path, capsys):
    path = tmp_path / "rig.toml"
    assert main(["rig", "init", "--out", str(path)]) == 0
    capsys.readouterr()
    rig = Rig.load(path)
    assert rig == Rig() and rig.base_dir == tmp_path
    code, data, _ = _cli(capsys, "rig", "check", str(path))
    assert code == 0 and data["wrist"]["d_m"] == pytest.approx(0.063)
    assert main(["rig", "init", "--out", str(path)]) == 2  # never replaced silently
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text,needle",
    [
        ("[wrist]\nd_mm = 63\n", "wrist.d_mm"),
        ("[wrist]\nd_m = -1\n", "wrist.d_m"),
        ("[handkerchief]\nunfolded_area_m2 = 'big'\n", "handkerchief.unfolded_area_m2"),
        ("[can.signals.joint_9]\nmessage = 'A'\nsignal = 'B'\n", "joint_9"),
        ("[can]\ndbc = 'missing.dbc'\n", "can.dbc and can.signals go together"),
        ("[wrist\n", "not valid TOML"),
    ],
)
def test_bad_rig_files_name_the_field(tmp_path, capsys, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code, _, err = _cli(capsys, "rig", "check", str(path))
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err


def test_session_rig_reads_only_inside_the_session(tmp_path):
    rig_dir = tmp_path / "s" / "rig"
    rig_dir.mkdir(parents=True)
    data = Rig().resolved()
    data["can"]["dbc"] = "../../outside.dbc"
    data["can"]["signals"] = {"joint_1": {"message": "A", "signal": "B"}}
    (rig_dir / "rig.json").write_text(json.dumps(data))
    from kerchief.errors import ConfigError

    with pytest.raises(ConfigError, match="inside"):
        session_protocol(tmp_path / "s")


@pytest.fixture(scope="module")
def rig_session(tmp_path_factory):
    """The twin recorded with tests/data/rig/other_rig.toml, then processed with no flag."""
    root = tmp_path_factory.mktemp("rig")
    rig_file = root / "my_rig.toml"  # a rig file and its DBC somewhere of the user's
    shutil.copy(DATA / "other_rig.toml", rig_file)
    shutil.copy(DATA / "other_wrist.dbc", root / "other_wrist.dbc")
    session = root / "session"
    argv = ["record", "--camera", "sim", "--rig", str(rig_file), "--duration-s", "2",
            "--out", str(session), "--quiet", "--json"]  # fmt: skip
    assert main(argv) == 0
    (root / "other_wrist.dbc").unlink()  # the session must not need the user's files
    assert main(["process", str(session), "--no-report", "--quiet", "--json"]) == 0
    return session


def test_rig_session_decodes_to_the_twins_truth(rig_session, capsys):
    manifest = json.loads((rig_session / "session.json").read_text())
    assert manifest["wrist"]["d_m"] == pytest.approx(0.070)
    assert manifest["handkerchief"]["tip_radius_m"] == pytest.approx(0.22)
    assert (rig_session / "rig" / "wrist.dbc").is_file()
    # kerchief's default protocol finds no encoder frame in this traffic: the rig's is used
    proto = session_protocol(rig_session)
    assert 0x1A0 in proto.known_frame_ids and 0x310 not in proto.known_frame_ids
    metrics = pd.read_parquet(rig_session / "derived" / "metrics.parquet")
    truth = pd.read_csv(rig_session / "truth" / "frames.csv").set_index("index")
    t = truth.loc[metrics["frame_index"]]
    beta_err = np.abs(metrics["meas_beta_rad"].to_numpy() - t["beta_rad"].to_numpy())
    assert np.isfinite(beta_err).mean() > 0.9 and np.nanmedian(beta_err) < 2e-3
    summary = json.loads((rig_session / "derived" / "summary.json").read_text())
    assert summary["tracking_rmse_mm"] is not None and summary["tracking_rmse_mm"] < 10
    unfolding_err = np.abs(metrics["unfolding"].to_numpy() - t["unfolding"].to_numpy())
    assert np.nanmedian(unfolding_err) < 0.05
    code, info, _ = _cli(capsys, "info", str(rig_session))
    assert code == 0 and info["can_messages"] > 0 and info["can_unknown"] == 0


def test_measure_cloth_gives_the_unfolded_area_of_a_flat_cloth(rig_session, capsys):
    code, data, err = _cli(capsys, "rig", "measure-cloth", str(rig_session), "--frame", "40")
    assert code == 0, err
    assert data["unfolded_area_m2"] == pytest.approx(data["area_m2_per_pixel"])
    assert 0 < data["unfolded_area_m2"] < 0.2
    code, _, err = _cli(capsys, "rig", "measure-cloth", str(rig_session), "--frame", "99999")
    assert code == 2 and "no readable frame" in err


def test_the_rigs_segmentation_defaults_apply_unless_a_flag_says_otherwise(
    rig_session, tmp_path, capsys
):
    session = tmp_path / "s"
    shutil.copytree(rig_session, session, ignore=shutil.ignore_patterns("derived"))
    stored = session / "rig" / "rig.json"
    rig = json.loads(stored.read_text())
    rig["segmentation"]["prompt_box"] = "20,20,620,460"
    stored.write_text(json.dumps(rig))
    code, summary, err = _cli(capsys, "process", str(session), "--no-report", "--no-sim")
    assert code == 0, err
    assert summary["options"]["prompt_box"] == "20,20,620,460"
    code, summary, err = _cli(capsys, "process", str(session), "--no-report", "--no-sim",
                              "--prompt-point", "320,240")  # fmt: skip
    assert code == 0 and summary["options"]["prompt_box"] is None
    assert summary["options"]["prompt_points"] == ["320,240"]


def _rig_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "my_rig.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text,needle",
    [
        ('[camera]\nfps = "30"\n', "camera.fps"),  # strict: a string is not a number
        ("[can]\nbitrate = true\n", "can.bitrate"),
        # what the controller would refuse mid-record is refused by `rig check`
        ("[wrist]\nw_m = 0.030\n", "wrist.tendon_travel_m"),
        ("[wrist]\nmotor_velocity_rev_s = 40.0\n", "wrist.motor_velocity_rev_s"),
        (
            "[can]\ndbc = 'my_wirst.dbc'\n[can.signals.joint_1]\nmessage = 'A'\nsignal = 'B'\n",
            "can.dbc: DBC file",
        ),  # fmt: skip
    ],
)
def test_rig_check_runs_every_check_and_names_file_and_field(tmp_path, capsys, text, needle):
    path = _rig_file(tmp_path, text)
    code, _, err = _cli(capsys, "rig", "check", str(path))
    assert code == 2 and needle in err and str(path) in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_a_wrong_signal_names_the_rig_file_and_role(tmp_path, capsys):
    text = (DATA / "other_rig.toml").read_text().replace('signal = "Angle_B"', 'signal = "Nope"')
    path = _rig_file(tmp_path, text)
    shutil.copy(DATA / "other_wrist.dbc", tmp_path / "other_wrist.dbc")
    code, _, err = _cli(capsys, "rig", "check", str(path))
    assert code == 2 and f"{path}: can.signals.joint_2:" in err and "'Nope'" in err, err


def test_the_unfolded_area_is_derived_once_from_the_tip_radius(tmp_path, capsys):
    path = _rig_file(tmp_path, "[handkerchief]\ntip_radius_m = 0.25\n")
    code, data, _ = _cli(capsys, "rig", "check", str(path))
    # the star's area scales with the square of its tip radius; the paper's cloth (tip
    # radius 0.275 m) has its 8 centroids at 0.1565 m, an octagon of 2 sqrt(2) r^2
    expected = 2 * np.sqrt(2) * 0.1565**2 * (0.25 / 0.275) ** 2
    assert code == 0, data
    assert data["handkerchief"]["unfolded_area_m2"] == pytest.approx(expected, rel=2e-3)
    rig = Rig.load(path)
    session = tmp_path / "s"
    session.mkdir()
    from kerchief.capture.manifest import write_manifest
    from kerchief.twin.run import TwinRun

    write_manifest(session, TwinRun().manifest())
    manifest = rig.attach(session)
    stored = json.loads((session / "rig" / "rig.json").read_text())
    assert manifest.handkerchief.unfolded_area_m2 == stored["handkerchief"]["unfolded_area_m2"]


@pytest.mark.parametrize(
    "rig_text,flags,needle",
    [
        ("[wrist]\nw_m = 0.030\n", [], "wrist.tendon_travel_m"),
        ("", ["--unfolded-area-m2", "0.08"], "--unfolded-area-m2"),
        ("[handkerchief]\nunfolded_area_m2 = 0.05\n", [], "handkerchief.unfolded_area_m2"),
        ("[camera]\nexposure_us = 5000\n", [], "camera.exposure_us"),
    ],
)
def test_a_record_the_twin_cannot_honour_is_one_line_and_leaves_no_session(
    tmp_path, capsys, rig_text, flags, needle
):
    path = _rig_file(tmp_path, rig_text)
    out = tmp_path / "session"
    argv = ["record", "--camera", "sim", "--rig", str(path), "--duration-s", "1",
            "--out", str(out), "--quiet", *flags]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_the_twin_runs_with_the_rigs_limits_and_control_rate(tmp_path, capsys, monkeypatch):
    from kerchief.capture.session_reader import SessionReader
    from kerchief.control import protocol as protocol_module

    parsed = []  # every parse of a DBC file (kerchief's own built-in one is not a file)
    load = protocol_module._load_database
    monkeypatch.setattr(
        protocol_module, "_load_database",
        lambda path: (parsed.append(path) if path is not None else None) or load(path),
    )  # fmt: skip
    text = (
        (DATA / "other_rig.toml")
        .read_text()
        .replace(
            "fingertip_offset_m = 0.140",
            "fingertip_offset_m = 0.140\ntendon_travel_m = 0.004\ncontroller_hz = 250",
        )
    )
    path = _rig_file(tmp_path, text)
    shutil.copy(DATA / "other_wrist.dbc", tmp_path / "other_wrist.dbc")
    out = tmp_path / "session"
    code, data, err = _cli(capsys, "record", "--camera", "sim", "--rig", str(path),
                           "--duration-s", "1", "--out", str(out), "--quiet")  # fmt: skip
    assert code == 0, err
    assert len(parsed) == 1  # the DBC is parsed once per record
    counts = data["controller"]
    assert counts["clamps"]["tendon_travel"] > 0  # 4 mm of travel clips a 0.22 m spin
    rig = Rig.load(path)
    cmd_id = rig.protocol().frame_id("motor_cmd_1")
    reader = SessionReader(out)
    t = [m.timestamp for m in reader.can_messages() if m.arbitration_id == cmd_id]
    rate_hz = (len(t) - 1) / (t[-1] - t[0])
    assert rate_hz == pytest.approx(250, rel=0.02)
    stored = json.loads((out / "session.json").read_text())
    assert stored["extra"]["controller"] == counts
    from kerchief.reports.session_report import details_html

    page = details_html({"controller": counts})  # what the report shows of them
    clipped = counts["clamps"]["tendon_travel"]
    assert "commands clipped by tendon_travel" in page and f"<td>{clipped} (" in page
    total = counts["clamps"]["commands_clipped"]
    assert f"commands clipped by any limit</td><td>{total} (" in page
    assert "clipped by commands_clipped" not in page


def test_a_sim_param_that_contradicts_the_rigs_cloth_is_refused(tmp_path, capsys):
    path = _rig_file(tmp_path, "[handkerchief]\ntip_radius_m = 0.25\n")
    out = tmp_path / "session"
    code = main(["record", "--camera", "sim", "--rig", str(path), "--duration-s", "1",
                 "--out", str(out), "--quiet", "--sim-param", "tip_radius_m=0.2"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "handkerchief.tip_radius_m" in err and not out.exists(), err


def test_the_stored_dbc_enters_the_resume_hash(rig_session, tmp_path):
    from kerchief.processing.resume import inputs_hash

    session = tmp_path / "s"
    shutil.copytree(rig_session, session, ignore=shutil.ignore_patterns("derived"))
    before = inputs_hash(session, {})
    with open(session / "rig" / "wrist.dbc", "a") as f:
        f.write("\n")
    assert inputs_hash(session, {}) != before
