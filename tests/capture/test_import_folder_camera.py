"""``kerchief import folder`` with a user's camera (--fx --fy --cx --cy --depth-scale, or
--calibration FILE), checked end to end against the analytic area of a flat square:
a 0.2 m x 0.2 m square 1.0 m in front of a pinhole camera of focal length f covers
(0.2 f)^2 pixels, and the per-pixel area sum Z^2/(fx fy) over them is 0.04 m^2."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from kerchief.capture.manifest import read_manifest
from kerchief.cli import main
from kerchief.errors import ConfigError
from kerchief.sources.folder import FolderCalibration, load_calibration

SIDE_M, Z_M = 0.2, 1.0


def square_folder(root, size_wh, f_px, depth_size_wh=None, depth_f_px=None, units_per_m=1000):
    """A TUM-layout folder: a grey square (colour) on a plane at Z_M (depth)."""
    w, h = size_wh
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    half = SIDE_M * f_px / (2 * Z_M)
    color = np.full((h, w, 3), 40, np.uint8)
    x0, x1 = int(round(w / 2 - half)), int(round(w / 2 + half))
    y0, y1 = int(round(h / 2 - half)), int(round(h / 2 + half))
    color[y0:y1, x0:x1] = 200
    dw, dh = depth_size_wh or size_wh
    depth = np.full((dh, dw), int(round(Z_M * units_per_m)), np.uint16)
    for i in range(3):
        t = f"7.{i * 33333:06d}"
        cv2.imwrite(str(root / "rgb" / f"{t}.png"), color)
        cv2.imwrite(str(root / "depth" / f"{t}.png"), depth)
    mask = np.zeros((h, w), np.uint8)
    mask[y0:y1, x0:x1] = 255
    cv2.imwrite(str(root / "mask.png"), mask)
    return (x1 - x0) * (y1 - y0)


def cli(capsys, *argv):
    rc = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else err)


def measured_area(capsys, session, mask):
    rc, out = cli(capsys, "area", "--mask", str(mask), "--session", str(session), "--frame", "0")
    assert rc == 0, out
    return out


def test_flags_describe_the_camera(tmp_path, capsys):
    px = square_folder(tmp_path / "src", (320, 240), 400.0)
    rc, out = cli(capsys, "import", "folder", str(tmp_path / "src"), "--out", str(tmp_path / "s"),
                  "--fx", "400", "--fy", "400", "--cx", "160", "--cy", "120",
                  "--depth-scale", "0.001")  # fmt: skip
    assert rc == 0, out
    cam = read_manifest(tmp_path / "s").camera
    assert (cam.color.fx, cam.color.cy, cam.depth_scale_m, cam.depth_registered) == (
        400.0, 120.0, 0.001, True,
    )  # fmt: skip
    area = measured_area(capsys, tmp_path / "s", tmp_path / "src" / "mask.png")
    assert area["mask_px"] == px
    assert area["area_m2_per_pixel"] == pytest.approx(px * Z_M**2 / 400.0**2, rel=1e-6)
    assert area["area_m2_per_pixel"] == pytest.approx(SIDE_M**2, rel=0.02)


def test_default_tum_camera_is_wrong_for_another_camera(tmp_path, capsys):
    """Without the flags the TUM defaults (fx 517, 5000 units/m) misread the same folder."""
    square_folder(tmp_path / "src", (320, 240), 400.0)
    assert (
        cli(capsys, "import", "folder", str(tmp_path / "src"), "--out", str(tmp_path / "s"))[0] == 0
    )
    area = measured_area(capsys, tmp_path / "s", tmp_path / "src" / "mask.png")
    assert area["area_m2_per_pixel"] < 0.5 * SIDE_M**2  # 1000 units read as 0.2 m


def test_calibration_file_with_unregistered_depth(tmp_path, capsys):
    """Depth at half the colour's size with its own intrinsics: the session says it is not
    registered, and measuring registers it and still finds the square's area."""
    px = square_folder(tmp_path / "src", (320, 240), 400.0, (160, 120), 200.0)
    calib = tmp_path / "camera.json"
    calib.write_text(json.dumps({
        "color": {"fx": 400, "fy": 400, "cx": 160, "cy": 120},
        "depth": {"fx": 200, "fy": 200, "cx": 80, "cy": 60},
        "depth_scale_m": 0.001,
        "depth_to_color": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "translation_m": [0, 0, 0]},
    }))  # fmt: skip
    rc, out = cli(capsys, "import", "folder", str(tmp_path / "src"), "--out", str(tmp_path / "s"),
                  "--calibration", str(calib))  # fmt: skip
    assert rc == 0, out
    cam = read_manifest(tmp_path / "s").camera
    assert cam.depth_registered is False and (cam.depth.width, cam.depth.fx) == (160, 200.0)
    area = measured_area(capsys, tmp_path / "s", tmp_path / "src" / "mask.png")
    assert area["mask_px"] == px
    assert area["area_m2_per_pixel"] == pytest.approx(SIDE_M**2, rel=0.03)


def test_unregistered_depth_without_its_intrinsics_is_refused(tmp_path, capsys):
    square_folder(tmp_path / "src", (320, 240), 400.0, (160, 120))
    rc, err = cli(capsys, "import", "folder", str(tmp_path / "src"), "--out", str(tmp_path / "s"),
                  "--fx", "400", "--fy", "400", "--cx", "160", "--cy", "120")  # fmt: skip
    assert rc == 2 and "not registered" in err and "--calibration" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--fx", "400", "--fy", "400"], "all of --fx --fy --cx --cy"),
        (["--fx", "-1", "--fy", "400", "--cx", "1", "--cy", "1"], "must be > 0"),
        (["--depth-scale", "0"], "depth scale"),
        (["--calibration", "missing.json"], "calibration file"),
    ],
)
def test_bad_camera_flags_are_one_line_errors(tmp_path, capsys, argv, needle):
    square_folder(tmp_path / "src", (64, 48), 100.0)
    rc, err = cli(capsys, "import", "folder", str(tmp_path / "src"), "--out", str(tmp_path / "s"),
                  *argv)  # fmt: skip
    assert rc == 2 and needle in err and err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_load_calibration_checks_its_keys(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"fx": 1, "fy": 2, "cx": 3, "cy": 4, "depth_scale_m": 0.001}))
    assert load_calibration(path) == FolderCalibration((1, 2, 3, 4), 0.001)
    for bad, needle in (
        ({"fx": 1, "fy": 2, "cx": 3}, "exactly the keys"),
        ({"color": {"fx": 1, "fy": 2, "cx": 3, "cy": 4}, "fx": 1}, "once"),
        ({"fx": 1, "fy": 2, "cx": 3, "cy": 4, "baseline": 1}, "unknown keys"),
        ({"fx": "a", "fy": 2, "cx": 3, "cy": 4}, "numbers"),
        ([1, 2], "JSON object"),
    ):
        path.write_text(json.dumps(bad))
        with pytest.raises(ConfigError, match=needle):
            load_calibration(path)
    path.write_text("{")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_calibration(path)
