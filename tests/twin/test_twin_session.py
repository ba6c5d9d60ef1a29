import json

import numpy as np
import pytest

from kerchief.capture.clock import fit_clock, frame_timing
from kerchief.capture.session_reader import SessionReader
from kerchief.errors import ConfigError
from kerchief.stage.measure import Calibration
from kerchief.twin.config import TwinCamera, TwinClock, TwinConfig
from kerchief.twin.run import TwinRun, record_twin_session
from kerchief.twin.truth import read_truth


@pytest.fixture(scope="module")
def vga_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("twin") / "vga"
    cfg = TwinConfig(clock=TwinClock(frame_drop_probability=0.05))
    result = record_twin_session(out, "accel", duration_s=2.0, seed=3, config=cfg)
    return out, result


def test_vga_session_reads_back_frame_for_frame(vga_session):
    out, result = vga_session
    truth = read_truth(out)
    delivered = truth[truth.delivered == 1]
    assert len(truth) == 60  # 2 s at 30 fps, dropped frames included
    assert result.frames_dropped == len(truth) - len(delivered) > 0
    reader = SessionReader(out)
    cam = reader.manifest.camera
    assert (cam.color.width, cam.color.height, cam.fps) == (640, 480, 30.0)
    frames = list(reader.frames())
    assert not reader.problems
    assert [f.index for f in frames] == delivered["index"].tolist()
    assert [f.t_ns for f in frames] == delivered["host_t_ns"].tolist()
    assert [f.device_t_ns for f in frames] == delivered["device_t_ns"].tolist()
    scale = cam.depth_scale_m
    # two sensors: depth in its own frame, registered to colour to be read under a mask
    assert cam.depth.fx < 0.7 * cam.color.fx and not cam.depth_registered
    calibration = Calibration.from_manifest(reader.manifest)
    assert calibration.needs_registration
    for f, row in zip(frames, delivered.itertuples(), strict=True):
        assert f.color.shape == (480, 640, 3) and f.depth.shape == (480, 640)
        r, g = f.color[..., 0].astype(int), f.color[..., 1].astype(int)
        red = r > 2 * g + 20  # red fabric, shaded down to ~0.3, on a beige ground
        assert abs(int(red.sum()) - row.silhouette_px) <= 0.03 * row.silhouette_px + 50
        f = calibration.registered(f)
        valid = f.depth[red] > 0
        assert valid.mean() > 0.9  # holes: 1 % random plus edge holes and flying pixels
        assert np.median(f.depth[red][valid]) * scale == pytest.approx(row.median_depth_m, abs=0.01)


def test_truth_is_consistent(vga_session):
    out, _ = vga_session
    truth = read_truth(out)
    m = json.loads((out / "session.json").read_text())
    area = m["handkerchief"]["unfolded_area_m2"]
    np.testing.assert_allclose(truth.unfolding, truth.area_m2 / area, rtol=1e-12)
    # the camera sees the same cloth: pinhole area of the silhouette vs. projected area
    # (they differ by the cloth's tilt and drape, so only roughly)
    assert np.all(truth.silhouette_area_m2 > 0.5 * truth.area_m2)
    # joint truth: beta grows as the accel ramp starts (after the 0.5 s approach)
    assert truth.beta_rad.iloc[-1] > truth.beta_rad.iloc[0] + 0.05
    clock = json.loads((out / "truth" / "clock.json").read_text())
    assert clock["drift_ppm"] == 40.0
    cloth = np.load(out / "truth" / "cloth.npz")["positions_m"]
    assert cloth.shape == (60, 8, 3)
    timing = frame_timing(truth.device_t_ns[truth.delivered == 1].to_numpy(), 30.0)
    assert timing.dropped_frames == int((truth.delivered == 0).sum())


def test_session_can_traffic_is_the_wrist_protocol(vga_session):
    out, result = vga_session
    reader = SessionReader(out)
    msgs = list(reader.can_messages())
    assert len(msgs) == result.can_messages_written > 2 * 500 * 2  # 500 Hz commands x 2 motors
    from kerchief.control.protocol import WristProtocol

    known = WristProtocol().known_frame_ids
    assert all(m.arbitration_id in known for m in msgs)
    stamps = np.array([m.timestamp for m in msgs])
    assert np.all(np.diff(stamps) > 0)
    truth = read_truth(out)
    assert stamps[0] * 1e9 >= truth.exposure_t_ns.iloc[0]  # CAN on the same host clock


def test_sync_recovers_injected_offset_and_drift(tmp_path):
    # 90 fps for 3 s gives 270 frames: enough for a 10 ppm drift bound at 0.3 ms jitter
    cam = TwinCamera(width=120, height=90, fps=90.0, hfov_deg=69.0)
    cfg = TwinConfig(camera=cam, clock=TwinClock(drift_ppm=-55.0, device_start_ns=987_654_321))
    record_twin_session(tmp_path / "s", "accel", duration_s=3.0, seed=11, config=cfg)
    _, device, host = SessionReader(tmp_path / "s").timestamps()
    fit = fit_clock(device, host)
    clock = json.loads((tmp_path / "s" / "truth" / "clock.json").read_text())
    # true lower-envelope mapping evaluated at the fit's reference frame
    d = fit.ref_device_ns - clock["ref_device_ns"]
    true_host = clock["ref_host_ns"] + d * (1 + clock["drift_ppm"] * 1e-6)
    true_offset_ns = true_host - fit.ref_device_ns
    assert abs(fit.offset_ns - true_offset_ns) < 1e6
    assert abs(fit.drift_ppm - clock["drift_ppm"]) < 10.0


def test_twin_is_deterministic_for_a_seed():
    cfg = TwinConfig(camera=TwinCamera(width=64, height=48))

    def run(seed):
        steps = list(TwinRun("accel", 0.3, seed, cfg).steps())
        return [(s.truth, s.frame.color if s.frame else None) for s in steps]

    a, b, c = run(5), run(5), run(6)
    assert [t for t, _ in a] == [t for t, _ in b]
    assert all(
        (x is None and y is None) or np.array_equal(x, y)
        for (_, x), (_, y) in zip(a, b, strict=True)
    )
    assert [t["host_t_ns"] for t, _ in a] != [t["host_t_ns"] for t, _ in c]


def test_twin_settings_are_validated():
    with pytest.raises(ConfigError, match="fps"):
        TwinCamera(fps=0)
    with pytest.raises(ConfigError, match="duration_s"):
        TwinRun("accel", duration_s=-1)
    with pytest.raises(ConfigError):
        TwinRun("nosuchstrategy", duration_s=1)


def test_control_in_a_child_process_gives_the_same_session():
    cam = TwinCamera(width=64, height=48)
    runs = []
    for in_process in (False, True):
        cfg = TwinConfig(camera=cam, control_process=in_process)
        steps = list(TwinRun("accel", 0.3, 4, cfg).steps())
        runs.append(
            (
                [s.truth for s in steps],
                [
                    (m.timestamp, m.arbitration_id, bytes(m.data))
                    for s in steps
                    for m in s.can_messages
                ],
            )
        )
    assert runs[0] == runs[1]
    assert len(runs[0][1]) > 100


def test_twin_as_a_frame_source():
    from kerchief.twin.source import TwinSource

    cfg = TwinConfig(
        camera=TwinCamera(width=64, height=48), clock=TwinClock(frame_drop_probability=0.3)
    )
    with TwinSource("accel", 0.5, seed=8, config=cfg) as src:
        frames = list(src)
        assert src.camera().color.width == 64
    truth = [s.truth for s in TwinRun("accel", 0.5, 8, cfg).steps()]
    assert [f.index for f in frames] == [t["index"] for t in truth if t["delivered"]]
    assert len(frames) < len(truth)
