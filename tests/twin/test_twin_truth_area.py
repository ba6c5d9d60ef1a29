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


def _measured(root, strategy: str, seed: int, width: int, height: int):
    session = root / f"{strategy}-{width}x{height}"
    cfg = TwinConfig(camera=TwinCamera(width=width, height=height))
    record_twin_session(session, strategy, duration_s=4.0, seed=seed, config=cfg)
    process_session(session, simulate=False, write_report=False)
    m = pd.read_parquet(session / "derived" / "metrics.parquet")
    truth = read_truth(session).set_index("index").loc[m["frame_index"]]
    return session, m, truth


@pytest.mark.parametrize(("width", "height"), [(320, 240), (424, 240)])
def test_area_is_unbiased_at_small_d435_modes(tmp_path, width, height):
    _, m, truth = _measured(tmp_path, "accel", 3, width, height)
    late = (m["t_ns"] - m["t_ns"].iloc[0]).to_numpy() > 1.5e9  # the cloth spread out
    rel = (m["area_m2_per_pixel"].to_numpy() / truth["area_m2"].to_numpy() - 1.0)[late]
    rel = rel[np.isfinite(rel)]
    assert rel.size > 50
    # before the projected-area form these modes read 1.2-1.7 % high
    assert abs(np.median(rel)) < 0.01
    assert np.median(np.abs(rel)) < 0.01
    err = np.abs(m["unfolding"].to_numpy() - truth["unfolding"].to_numpy())[late]
    assert np.nanmedian(err) < 0.01


@pytest.fixture(scope="module")
def folded(tmp_path_factory):
    return _measured(tmp_path_factory.mktemp("folded"), "throw", 2, 320, 240)


def test_a_folded_cloth_is_flagged_and_measured_as_its_union(folded):
    session, m, truth = folded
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
