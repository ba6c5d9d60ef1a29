"""The twin as a D435 rig: two sensors, depth in its own frame, stereo artefacts, and the
pipeline against the twin's truth with depth registration on and off."""

from __future__ import annotations

import shutil

import can
import numpy as np
import pytest

from kerchief.capture.session_reader import SessionReader
from kerchief.control.simulated_wrist import WristDynamics
from kerchief.errors import ConfigError
from kerchief.metrics.series import detect_steady_state
from kerchief.processing.process import (
    STEADY_MIN_DURATION_S,
    STEADY_TOLERANCE,
    STEADY_WINDOW_S,
    process_session,
)
from kerchief.twin.config import TwinCamera, TwinConfig, TwinScene
from kerchief.twin.render import (
    NoiseBank,
    SceneShader,
    fan_attributes,
    fan_triangles,
    noisy_depth,
    rasterize,
)
from kerchief.twin.run import record_twin_session
from kerchief.twin.sensor import SensorPair
from kerchief.twin.truth import read_truth

# D435 units at 640x480 as rs-enumerate-devices lists them (librealsense #7300: colour fx
# 612.4; realsense-ros #2788: depth / IR 1 fx 384.2; orb_slam_2_ros #46: depth-to-colour
# translation 14.6 mm): the twin's defaults must be that camera
D435_COLOR_FX, D435_DEPTH_FX, D435_BASELINE_M = 612.4, 384.2, 0.0146
SMALL = TwinCamera(width=320, height=240)  # both sensors at half size, same fields of view


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("rig") / "twin"
    # the spin is steady from ~4.5 s on (seed 3), and steadiness needs 2 s of it
    record_twin_session(out, "accel", duration_s=8.0, seed=3, config=TwinConfig(camera=SMALL))
    return out


def _steady_error(session, register: bool, tag: str) -> tuple[float, float, dict]:
    """(|steady mean - truth's|, |CV - truth's|, summary) of a copy of the session."""
    copy = session.parent / f"{session.name}-{tag}"
    if not copy.exists():
        shutil.copytree(session, copy)
    summary = process_session(copy, write_report=False, simulate=False, register_depth=register)
    import pandas as pd

    metrics = pd.read_parquet(copy / "derived" / "metrics.parquet")
    truth = read_truth(copy)
    truth = truth[truth["delivered"] == 1].set_index("index")
    true_u = truth.loc[metrics["frame_index"], "unfolding"].to_numpy()
    steady = detect_steady_state(
        metrics["t_ns"].to_numpy(), true_u, STEADY_WINDOW_S, STEADY_TOLERANCE, STEADY_MIN_DURATION_S
    )
    assert steady.found
    mean = summary["unfolding_steady_mean"]
    mean_err = abs(mean - steady.mean) if mean is not None else np.inf
    cv = summary["unfolding_cv"]
    cv_err = abs(cv - steady.cv) if cv is not None else np.inf
    return mean_err, cv_err, summary


def test_the_rig_is_a_d435(session):
    cam = SessionReader(session).manifest.camera
    default = TwinConfig().camera
    assert (default.width, default.height) == (640, 480)
    # at 320x240 every focal length halves
    assert cam.color.fx * 2 == pytest.approx(D435_COLOR_FX, rel=0.01)
    assert cam.depth.fx * 2 == pytest.approx(D435_DEPTH_FX, rel=0.01)
    t = np.asarray(cam.depth_to_color.translation_m)
    assert np.linalg.norm(t) == pytest.approx(D435_BASELINE_M, rel=0.1)
    r = np.asarray(cam.depth_to_color.rotation)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert 0 < np.degrees(np.arccos((np.trace(r) - 1) / 2)) < 1.0  # a slight rotation
    assert not cam.depth_registered


def test_depth_sensor_sees_the_cloth_smaller_and_shadowed_on_its_left(session):
    reader = SessionReader(session)
    truth = read_truth(session).set_index("index")
    frames = list(reader.frames())[-20:]
    bg_m = TwinScene().background_distance_m
    left, right, ratio = [], [], []
    for f in frames:
        z = f.depth * reader.manifest.camera.depth_scale_m
        cloth = (z > 0) & (z < 0.5 * (bg_m + 0.8))
        ratio.append(cloth.sum() / truth.loc[f.index, "silhouette_px"])
        rows = np.flatnonzero(cloth.sum(axis=1) > 10)
        for y in rows[len(rows) // 3 : 2 * len(rows) // 3]:  # the cloth's middle rows
            xs = np.flatnonzero(cloth[y])
            x0, x1 = xs.min(), xs.max()
            left.append(np.mean(z[y, max(x0 - 4, 0) : x0 - 1] == 0))
            right.append(np.mean(z[y, x1 + 2 : x1 + 5] == 0))
    # fx 384 against 612: the cloth covers (384/612)^2 = 0.39 of the colour pixels
    assert np.median(ratio) == pytest.approx((D435_DEPTH_FX / D435_COLOR_FX) ** 2, rel=0.1)
    assert np.mean(left) > 0.8 > 0.2 > np.mean(right)


def test_depth_noise_grows_with_the_square_of_depth():
    bank = NoiseBank(200, 200, seed=5)
    sigmas = []
    for z_m in (0.5, 1.0, 2.0):
        d = noisy_depth(np.full((200, 200), z_m, np.float32), bank, 1e-4, 0.0035, 0.0, 0.0)
        sigmas.append(np.std(d * 1e-4))
    np.testing.assert_allclose(sigmas, [0.0035 * z**2 for z in (0.5, 1.0, 2.0)], rtol=0.05)


def test_pipeline_matches_truth_with_registration_and_not_without(session):
    mean_err, cv_err, summary = _steady_error(session, True, "registered")
    assert mean_err < 0.02 and cv_err < 0.005
    off_mean_err, _, off = _steady_error(session, False, "raw")
    # raw depth under the colour mask reads the background around the cloth
    assert off_mean_err > max(0.05, 3 * mean_err)
    assert off["options"]["register_depth"] is False
    # the hardware-like wrist tracks as the paper's hardware does (2.88 mm)
    assert 2.0 <= summary["tracking_rmse_mm"] <= 4.0
    assert summary["wrist_source"] == "joint_encoders"


def test_a_session_without_joint_encoders_reports_motor_derived_tracking(session, tmp_path):
    copy = tmp_path / "odrive-only"
    shutil.copytree(session, copy, ignore=shutil.ignore_patterns("derived"))
    with can.BLFReader(str(session / "can.blf")) as reader:
        kept = [m for m in reader if m.arbitration_id != 0x310]  # no Joint_Encoders frames
    (copy / "can.blf").unlink()
    with can.BLFWriter(str(copy / "can.blf")) as writer:
        for msg in kept:
            writer.on_message_received(msg)
    summary = process_session(copy, write_report=False, simulate=False)
    assert summary["wrist_source"] == "motor_encoders"
    assert summary["tracking_samples"] > 0 and summary["tracking_rmse_mm"] is not None


def _render_star(fold_m: float, scene: TwinScene) -> tuple[np.ndarray, np.ndarray]:
    """A star of 8 particles at 0.2 m, alternately raised by ``fold_m`` (folds), 0.8 m up."""
    th = np.arange(8) * np.pi / 4
    x = np.stack([0.2 * np.cos(th), 0.2 * np.sin(th), fold_m * (-1.0) ** np.arange(8)], 1)
    tris = fan_triangles(np.zeros(3), x, np.array([0.0, 0.0, 0.8]))
    k = SensorPair(TwinCamera(width=320, height=240)).color
    material = x[:, :2]
    attrs = fan_attributes(tris, material, scene.light_dir, scene.ambient, scene.pattern != "none")
    _, tri, attr_img = rasterize(tris, k, attrs)
    shader = SceneShader(scene, np.zeros((k.height, k.width, 3), np.float32), None, 0.0)
    return shader(tri, attr_img), tri >= 0


def test_cloth_shading_follows_its_geometry_and_prints_a_pattern():
    flat, m_flat = _render_star(0.0, TwinScene())
    folded, m_fold = _render_star(0.08, TwinScene())
    red_flat, red_fold = flat[..., 0][m_flat].astype(float), folded[..., 0][m_fold].astype(float)
    assert np.ptp(red_flat) <= 1  # a flat cloth under a directional light: one brightness
    assert np.ptp(red_fold) > 40  # folds: the brightness follows the normals
    striped, m = _render_star(0.0, TwinScene(pattern="stripes", pattern_period_m=0.05))
    colours = {tuple(c) for c in striped[m]}
    assert len(colours) == 2  # fabric and print, no noise, flat
    assert tuple(TwinScene().fabric_rgb) != max(colours)  # the print is the lighter one


@pytest.mark.parametrize(
    "make",
    [
        lambda: TwinCamera(depth_offset_ms=40.0),  # more than a frame period at 30 fps
        lambda: TwinCamera(depth_to_color_translation_m=(0.0, 0.0)),
        lambda: TwinCamera(flying_pixel_probability=1.5),
        lambda: TwinScene(pattern="dots"),
        lambda: TwinScene(light_gradient=-0.1),
        lambda: WristDynamics(backlash_m=-1e-4),
        lambda: WristDynamics(can_latency_ms=float("nan")),
    ],
)
def test_settings_are_bounds_checked(make):
    with pytest.raises(ConfigError):
        make()
