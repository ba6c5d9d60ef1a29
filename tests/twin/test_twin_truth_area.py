"""The measured area and unfolding against the twin's truth table: unbiased at two D435
modes, and the same number on a cloth that folds over itself (truth = the union of the
cloth's projection, frames flagged ``folded``). Kept short: 4 s sessions, no simulator;
the five-mode table is bench/bench_area_modes.py (docs/area-accuracy.md)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from kerchief.processing.process import process_session
from kerchief.sim import SimParams
from kerchief.sim.unfolding import signed_polygon_area
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from kerchief.twin.truth import read_truth


def _measured(root, strategy: str, seed: int, width: int, height: int, report: bool = False):
    session = root / f"{strategy}-{width}x{height}"
    cfg = TwinConfig(camera=TwinCamera(width=width, height=height))
    record_twin_session(session, strategy, duration_s=4.0, seed=seed, config=cfg)
    summary = process_session(session, simulate=False, write_report=report)
    m = pd.read_parquet(session / "derived" / "metrics.parquet")
    truth = read_truth(session).set_index("index").loc[m["frame_index"]]
    return session, m, truth, summary


@pytest.mark.parametrize(("width", "height"), [(320, 240), (848, 480)])
def test_area_is_unbiased_at_low_and_high_d435_modes(tmp_path, width, height):
    """The issue's targets: per-frame area error median within 1 %, and the mean unfolding
    of the spread-out cloth within 0.01 of the truth's (a 4 s session is too short for
    the steady detector; bench/bench_area_modes.py checks the steady mean itself)."""
    _, m, truth, _ = _measured(tmp_path, "accel", 3, width, height)
    late = (m["t_ns"] - m["t_ns"].iloc[0]).to_numpy() > 2.5e9  # the cloth spread out
    rel = (m["area_m2_per_pixel"].to_numpy() / truth["area_m2"].to_numpy() - 1.0)[late]
    rel = rel[np.isfinite(rel)]
    assert rel.size > 30
    # before: 320x240 read 1.2-1.7 % high (perspective, flying pixels, hard edges); 848x480
    # ~1 % low (the depth band cut the leading edge that the depth, exposed 2 ms earlier,
    # had not seen yet)
    assert abs(np.median(rel)) < 0.01
    assert np.median(np.abs(rel)) < 0.01
    measured, true = m["unfolding"].to_numpy()[late], truth["unfolding"].to_numpy()[late]
    assert abs(np.nanmean(measured) - np.nanmean(true)) <= 0.01
    assert np.nanmedian(np.abs(measured - true)) < 0.01


@pytest.fixture(scope="module")
def folded(tmp_path_factory):
    return _measured(tmp_path_factory.mktemp("folded"), "throw", 2, 320, 240, report=True)


def test_a_folded_cloth_is_flagged_and_measured_as_its_union(folded):
    session, m, truth, _ = folded
    fold = truth["folded"].to_numpy() == 1
    assert fold.sum() >= 20  # the throw folds the cloth over itself
    overlap = truth["overlap_m2"].to_numpy()
    assert (overlap[fold] > 0.01 * SimParams().unfolded_area_m2).all()
    err = np.abs(m["unfolding"].to_numpy() - truth["unfolding"].to_numpy())
    assert np.nanmedian(err) <= 0.01
    assert np.nanmedian(err[fold]) <= 0.015
    # the signed outline area the truth used to report is far off exactly there: the
    # camera agrees with the union, not with it
    pos = np.load(session / "truth" / "cloth.npz")["positions_m"][m["frame_index"].to_numpy()]
    p = SimParams()
    signed = np.abs(signed_polygon_area(pos @ p.basis[:2].T)) / p.unfolded_area_m2
    assert np.nanmedian(np.abs(m["unfolding"].to_numpy() - signed)[fold]) > 0.03


def test_the_report_of_a_folded_session_says_it_folded(folded):
    session, m, truth, summary = folded
    fold = truth["folded"].to_numpy() == 1
    t_s = (m["t_ns"].to_numpy() - m["t_ns"].iloc[0]) * 1e-9
    block = summary["truth"]
    assert block["frames"] == len(m) and block["folded_frames"] == int(fold.sum()) > 0
    assert block["folded_window_s"] == pytest.approx([t_s[fold][0], t_s[fold][-1]])
    err = np.abs(m["unfolding"].to_numpy() - truth["unfolding"].to_numpy())
    assert block["median_abs_unfolding_error_folded"] == pytest.approx(np.nanmedian(err[fold]))
    assert block["measured_fold_signal"].startswith("none")
    html = (session / "derived" / "report" / "report.html").read_text()
    assert "Folded frames (twin truth)" in html and f"{int(fold.sum())} / {len(m)}" in html
    # a session without truth has no truth block
    (session / "truth" / "frames.csv").rename(session / "truth" / "frames.csv.away")
    try:
        assert "truth" not in process_session(session, simulate=False, write_report=False)
    finally:
        (session / "truth" / "frames.csv.away").rename(session / "truth" / "frames.csv")


def test_the_twin_records_at_the_rigs_camera_size(tmp_path, capsys):
    from kerchief.capture.rig import Rig
    from kerchief.cli import main
    from kerchief.twin.run import TwinRun

    rig = Rig().with_overrides(**{"camera.width": 848, "camera.height": 480, "camera.fps": 15.0})
    run = TwinRun("accel", 0.2, rig=rig)  # the twin built from the rig takes its camera mode
    cam = run.config.camera
    assert (cam.width, cam.height, cam.fps, cam.depth_size) == (848, 480, 15.0, (848, 480))
    manifest = run.manifest()
    assert (manifest.camera.color.width, manifest.camera.depth.height) == (848, 480)
    for bad in ("848", "0x480", "wide"):
        argv = ["record", "--camera-size", bad, "--duration-s", "0.1", "--out", str(tmp_path / "s")]
        assert main(argv) == 2
        assert "WIDTHxHEIGHT" in capsys.readouterr().err
