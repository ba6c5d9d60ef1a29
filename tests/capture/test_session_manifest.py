import json

import pytest

from kerchief.capture.manifest import (
    REFERENCE_UNFOLDED_AREA_M2,
    SessionManifest,
    default_camera,
    read_manifest,
    write_manifest,
)
from kerchief.errors import ConfigError, SessionError


def _manifest() -> SessionManifest:
    return SessionManifest(camera=default_camera(serial="123"))


def test_round_trip_keeps_every_field(tmp_path):
    m = _manifest()
    write_manifest(tmp_path, m)
    back = read_manifest(tmp_path)
    assert back == m
    k = back.camera.color_intrinsics()
    assert (k.width, k.height) == (640, 480)
    assert k.depth_scale == pytest.approx(0.001)
    assert back.wrist.to_geometry().d_m == pytest.approx(0.063)
    # 2*sqrt(2)*r_c^2 with r_c = 0.1565 m (DESIGN.md reference scene)
    assert pytest.approx(0.0693, abs=1e-4) == REFERENCE_UNFOLDED_AREA_M2


def test_wrong_value_names_field_and_file(tmp_path):
    write_manifest(tmp_path, _manifest())
    data = json.loads((tmp_path / "session.json").read_text())
    data["camera"]["color"]["fx"] = -5
    (tmp_path / "session.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError) as err:
        read_manifest(tmp_path)
    assert "camera.color.fx" in str(err.value)
    assert "session.json" in str(err.value)


def test_unknown_field_is_refused(tmp_path):
    write_manifest(tmp_path, _manifest())
    data = json.loads((tmp_path / "session.json").read_text())
    data["wrist"]["spool_radius_mm"] = 10
    (tmp_path / "session.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"wrist\.spool_radius_mm"):
        read_manifest(tmp_path)


def test_wrong_schema_version_and_bad_json(tmp_path):
    write_manifest(tmp_path, _manifest())
    data = json.loads((tmp_path / "session.json").read_text())
    data["schema_version"] = 99
    (tmp_path / "session.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="schema_version"):
        read_manifest(tmp_path)
    (tmp_path / "session.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        read_manifest(tmp_path)


def test_missing_manifest(tmp_path):
    with pytest.raises(SessionError, match="no session manifest"):
        read_manifest(tmp_path)
