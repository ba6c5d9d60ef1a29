"""LeRobot export of sessions with missing signals: no NaN or inf reaches a dataset.

Truth: the session's own derived/metrics.parquet (pandas: its NaN rows, ffill/bfill for the
fill rule) and the export read back with pyarrow and PyAV. A twin session is the real case
(its first camera frame comes before the first CAN sample); demo sessions with values
knocked out give every other case.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kerchief.cli import main
from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.lerobot_export import export_lerobot
from kerchief.datasets.video import decode_video
from kerchief.errors import ConfigError, DataError
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session

STATE = [
    "joint_1_rad",
    "joint_2_rad",
    "motor_pos_1_rev",
    "motor_pos_2_rev",
    "motor_vel_1_rev_s",
    "motor_vel_2_rev_s",
]
ACTION = ["motor_cmd_1_rev", "motor_cmd_2_rev"]
FEATURES = {
    "observation.state": STATE,
    "action": ACTION,
    "observation.unfolding_ratio": ["unfolding"],
    "observation.area_m2": ["area_m2"],
}
ALL = [c for cols in FEATURES.values() for c in cols]


def data_table(ds) -> pd.DataFrame:
    files = sorted((ds / "data").glob("*/*.parquet"))
    return pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)


def numeric(table: pd.DataFrame, key: str) -> np.ndarray:
    return np.stack(table[key].to_numpy()).astype(np.float64).reshape(len(table), -1)


def knocked_out(path, seed=0):
    """A 12-frame demo session whose metrics lose values the way real sessions do."""
    s = write_demo_session(path, n_frames=12, seed=seed)
    m = pd.read_parquet(s / "derived/metrics.parquet")
    m.loc[0, STATE + ACTION] = np.nan  # before the first wrist sample
    m.loc[4:5, "motor_vel_1_rev_s"] = np.nan  # a CAN gap in one signal
    m.loc[7, "motor_cmd_2_rev"] = np.inf
    m.loc[9, ["unfolding", "area_m2"]] = np.nan  # an empty mask
    m.to_parquet(s / "derived/metrics.parquet", index=False)
    return s, m


def test_twin_session_exports_without_nan_by_default(tmp_path, capsys):
    session = tmp_path / "twin"
    config = TwinConfig(camera=TwinCamera(width=64, height=48))
    record_twin_session(session, "accel", duration_s=1.0, seed=3, config=config)
    ds = tmp_path / "ds"
    assert main(["export", "lerobot", str(session), "--out", str(ds), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)  # processed first, then exported

    metrics = pd.read_parquet(session / "derived/metrics.parquet")
    bad = ~np.isfinite(metrics[ALL].to_numpy(np.float64)).all(axis=1)
    assert bad[0], "the twin's first frame comes before its first CAN sample"
    kept = metrics["frame_index"].to_numpy()[~bad]
    s = summary["sessions"][0]
    assert summary["missing"] == "drop" and summary["depth"] == "none"
    assert s["frames_dropped"] == int(bad.sum()) and s["frames"] == len(kept)
    assert s["missing_frames"]["observation.state"] >= 1

    table = data_table(ds)
    assert table["session_frame_index"].tolist() == kept.tolist()
    assert table["frame_index"].tolist() == list(range(len(kept)))
    np.testing.assert_array_equal(
        table["timestamp"], (np.arange(len(kept)) / 30).astype(np.float32)
    )
    info = json.loads((ds / "meta/info.json").read_text())
    stats = json.loads((ds / "meta/stats.json").read_text())
    for key, feat in info["features"].items():
        if feat["dtype"] in ("float32", "float64"):
            values = numeric(table, key)
            assert np.isfinite(values).all(), key
            np.testing.assert_allclose(stats[key]["mean"], values.mean(0), rtol=1e-6, atol=1e-12)
            np.testing.assert_allclose(stats[key]["min"], values.min(0))
    m = metrics.set_index("frame_index").loc[kept]
    np.testing.assert_array_equal(numeric(table, "action"), m[ACTION].to_numpy(np.float32))
    video, _ = decode_video(ds / "videos/observation.images.color/chunk-000/file-000.mp4")
    assert len(video) == len(kept)
    episodes = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert episodes[0]["length"] == len(kept)


def test_drop_leaves_out_exactly_the_frames_with_a_missing_value(tmp_path):
    s, m = knocked_out(tmp_path / "s")
    summary = export_lerobot([s], tmp_path / "ds")
    assert summary["sessions"][0]["frames_dropped"] == 5  # rows 0, 4, 5, 7, 9
    assert summary["sessions"][0]["missing_frames"] == {
        "observation.state": 3,
        "action": 2,
        "observation.unfolding_ratio": 1,
        "observation.area_m2": 1,
    }
    table = data_table(tmp_path / "ds")
    assert table["session_frame_index"].tolist() == [1, 2, 3, 6, 8, 10, 11]
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())
    state = m.set_index("frame_index").loc[[1, 2, 3, 6, 8, 10, 11], STATE].to_numpy(np.float32)
    np.testing.assert_array_equal(numeric(table, "observation.state"), state)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-5)
    assert stats["observation.state"]["count"] == [7]


def test_fill_holds_the_last_value_and_says_which_were_filled(tmp_path):
    s, m = knocked_out(tmp_path / "s")
    ds = tmp_path / "ds"
    summary = export_lerobot([s], ds, missing="fill")
    assert summary["missing"] == "fill" and summary["sessions"][0]["frames_dropped"] == 0
    table = data_table(ds)
    assert len(table) == 12
    info = json.loads((ds / "meta/info.json").read_text())
    assert info["features"]["signal_valid"]["names"] == list(FEATURES)
    valid = np.stack(table["signal_valid"].to_numpy())
    for j, (key, cols) in enumerate(FEATURES.items()):
        raw = m[cols].replace([np.inf, -np.inf], np.nan)
        expected = raw.ffill().bfill().to_numpy(np.float32)  # the documented rule
        np.testing.assert_array_equal(numeric(table, key), expected, err_msg=key)
        np.testing.assert_array_equal(valid[:, j], raw.notna().all(axis=1).to_numpy())
    assert summary["sessions"][0]["missing_frames"]["action"] == 2

    more, _ = knocked_out(tmp_path / "more", seed=1)
    with pytest.raises(ConfigError, match="exported with --missing fill, not drop"):
        export_lerobot([more], ds, append=True, missing="drop")
    assert export_lerobot([more], ds, append=True)["total_frames"] == 24  # the dataset's rule


def test_a_signal_missing_altogether_is_refused_in_one_line(tmp_path, capsys):
    s = write_demo_session(tmp_path / "s", n_frames=6)
    m = pd.read_parquet(s / "derived/metrics.parquet")
    m["motor_cmd_1_rev"] = np.nan
    m.to_parquet(s / "derived/metrics.parquet", index=False)
    ds = tmp_path / "ds"
    for missing in ("drop", "fill"):
        with pytest.raises(DataError, match=r"action \(motor_cmd_1_rev\) has no valid value"):
            export_lerobot([s], ds, missing=missing)
    code = main(["export", "lerobot", str(s), "--out", str(ds), "--no-process"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "import can" in err
    m.drop(columns=STATE).to_parquet(s / "derived/metrics.parquet", index=False)
    with pytest.raises(DataError, match="observation.state"):
        export_lerobot([s], ds)
    assert not ds.exists() and not list(tmp_path.glob(".ds.*"))


def test_depth_rgb_is_a_three_channel_video_of_the_documented_gray_map(tmp_path):
    s = write_demo_session(tmp_path / "s", n_frames=6, seed=2)
    ds = tmp_path / "ds"
    export_lerobot([s], ds, depth="rgb", codec="h264", crf=0)
    feat = json.loads((ds / "meta/info.json").read_text())["features"]["observation.images.depth"]
    assert feat["dtype"] == "video" and feat["shape"] == [48, 64, 3]
    assert feat["info"]["is_depth_map"] is False and feat["info"]["depth_near_m"] == 0.1
    video, _ = decode_video(ds / "videos/observation.images.depth/chunk-000/file-000.mp4")
    from kerchief.capture.session_reader import SessionReader

    depth = np.stack([f.depth for f in SessionReader(s).frames()]).astype(np.float64)
    # 1 at 0.1 m to 255 at 2.0 m, linear; this scene's depth lies inside that range
    gray = 1 + (depth - 100.0) * 254.0 / 1900.0
    assert np.abs(video.astype(np.float64) - gray[..., None]).max() <= 1.5
    assert np.ptp(video.astype(np.int16), axis=3).max() <= 1  # gray: the channels agree
