"""LeRobot export: files, values, statistics, append and crash safety (no lerobot needed).

The truth is read independently: the session's own metrics.parquet (pandas), its images
(SessionReader), and the export read back with pyarrow and PyAV. The real-lerobot check is
tests/test_export_lerobot_compat.py.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kerchief.capture.manifest import SessionManifest, default_camera
from kerchief.capture.session_reader import SessionReader
from kerchief.capture.session_writer import SessionWriter
from kerchief.cli import main
from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.lerobot_export import export_lerobot
from kerchief.datasets.video import decode_video, dequantize_depth_mm, quantize_depth_mm
from kerchief.errors import ConfigError, DataError

STATE = [
    "joint_1_rad",
    "joint_2_rad",
    "motor_pos_1_rev",
    "motor_pos_2_rev",
    "motor_vel_1_rev_s",
    "motor_vel_2_rev_s",
]
ACTION = ["motor_cmd_1_rev", "motor_cmd_2_rev"]


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    a = write_demo_session(root / "a", n_frames=20, seed=0, drop=(4, 5))
    b = write_demo_session(root / "b", n_frames=12, seed=1)
    c = write_demo_session(root / "c", n_frames=9, seed=2)
    return a, b, c


def data_table(ds) -> pd.DataFrame:
    files = sorted((ds / "data").glob("*/*.parquet"))
    return pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)


def psnr(a, b) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return math.inf if mse == 0 else 10 * math.log10(255**2 / mse)


def test_export_writes_complete_v3_dataset(sessions, tmp_path):
    a, b, _ = sessions
    ds = tmp_path / "ds"
    summary = export_lerobot([a, b], ds, depth="image")
    assert summary["total_episodes"] == 2 and summary["total_frames"] == 18 + 12
    info = json.loads((ds / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert info["total_episodes"] == 2 and info["total_frames"] == 30 and info["total_tasks"] == 1
    feats = info["features"]
    assert feats["observation.state"]["names"] == STATE and feats["action"]["names"] == ACTION
    assert feats["observation.images.color"]["dtype"] == "video"
    assert feats["observation.images.depth"]["info"] == {"is_depth_map": True, "depth_unit": "mm"}

    table = data_table(ds)
    assert set(table.columns) == {k for k, f in feats.items() if f["dtype"] != "video"}
    assert table["index"].tolist() == list(range(30))
    for ep, session in enumerate((a, b)):
        rows = table[table.episode_index == ep]
        metrics = pd.read_parquet(session / "derived/metrics.parquet").set_index("frame_index")
        m = metrics.loc[rows["session_frame_index"].to_numpy()]
        assert rows["frame_index"].tolist() == list(range(len(rows)))
        np.testing.assert_array_equal(
            rows["timestamp"], (np.arange(len(rows)) / 30).astype(np.float32)
        )
        np.testing.assert_array_equal(
            np.stack(rows["observation.state"]), m[STATE].to_numpy(np.float32)
        )
        np.testing.assert_array_equal(np.stack(rows["action"]), m[ACTION].to_numpy(np.float32))
        np.testing.assert_array_equal(
            rows["observation.unfolding_ratio"], m["unfolding"].astype(np.float32)
        )
        np.testing.assert_array_equal(rows["capture_t_ns"], m["t_ns"])
        # depth images are lossless, in mm (the sessions' depth scale is 1 mm)
        frames = list(SessionReader(session).frames())
        for frame, cell in zip(frames, rows["observation.images.depth"], strict=True):
            png = cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(png, frame.depth)
        video, t_s = decode_video(
            ds / f"videos/observation.images.color/chunk-000/file-{ep:03d}.mp4"
        )
        assert len(video) == len(rows)
        np.testing.assert_allclose(t_s, np.arange(len(rows)) / 30, atol=1e-6)
        # 64x48 frames: chroma subsampling limits quality; the 35 dB check runs at 320x240
        assert min(psnr(v, f.color) for v, f in zip(video, frames, strict=True)) > 30

    episodes = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["dataset_from_index"] for e in episodes] == [0, 18]
    assert [e["dataset_to_index"] for e in episodes] == [18, 30]
    assert episodes[1]["videos/observation.images.color/to_timestamp"] == pytest.approx(12 / 30)
    assert episodes[0]["kerchief/session"] == "a"
    tasks = pd.read_parquet(ds / "meta/tasks.parquet")
    assert tasks.index.name == "task" and tasks["task_index"].tolist() == [0]

    stats = json.loads((ds / "meta/stats.json").read_text())
    assert set(stats) == set(feats)
    state = np.stack(table["observation.state"]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-9)
    assert stats["observation.state"]["count"] == [30]
    color = np.stack([f.color for s in (a, b) for f in SessionReader(s).frames()])
    np.testing.assert_allclose(
        np.asarray(stats["observation.images.color"]["mean"]).ravel(),
        color.reshape(-1, 3).mean(0) / 255.0,
        rtol=1e-9,
    )
    assert np.asarray(stats["observation.images.color"]["max"]).shape == (3, 1, 1)


def test_append_keeps_old_files_and_pools_stats(sessions, tmp_path):
    a, b, c = sessions
    ds = tmp_path / "ds"
    export_lerobot([a, b], ds)
    old_file = ds / "data/chunk-000/file-000.parquet"
    old_bytes, old_inode = old_file.read_bytes(), old_file.stat().st_ino
    summary = export_lerobot([c], ds, append=True, task="another task")
    assert summary["total_episodes"] == 3 and summary["total_frames"] == 39
    assert old_file.read_bytes() == old_bytes and old_file.stat().st_ino == old_inode
    info = json.loads((ds / "meta/info.json").read_text())
    assert info["total_episodes"] == 3 and info["total_tasks"] == 2
    assert info["splits"] == {"train": "0:3"}
    table = data_table(ds)
    assert table["index"].tolist() == list(range(39))
    assert table[table.episode_index == 2]["task_index"].unique().tolist() == [1]
    new_eps = pq.read_table(ds / "meta/episodes/chunk-000/file-001.parquet").to_pylist()
    assert new_eps[0]["episode_index"] == 2 and new_eps[0]["dataset_from_index"] == 30
    stats = json.loads((ds / "meta/stats.json").read_text())
    act = np.stack(table["action"]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], act.mean(0), rtol=1e-9)
    np.testing.assert_allclose(stats["action"]["std"], act.std(0), rtol=1e-9)
    np.testing.assert_allclose(stats["index"]["max"], [38])
    assert not list(tmp_path.glob(".ds.*")), "staging folders left behind"


def test_fps_and_size_mismatch_refused_before_writing(sessions, tmp_path):
    a, _, _ = sessions
    ds = tmp_path / "ds"
    export_lerobot([a], ds, depth="image")
    before = (ds / "meta/info.json").read_bytes()
    fast = write_demo_session(tmp_path / "fast", n_frames=6, fps=60.0)
    with pytest.raises(ConfigError, match="60 fps but the dataset .* is 30 fps"):
        export_lerobot([fast], ds, append=True)
    big = write_demo_session(tmp_path / "big", n_frames=6, width=80, height=60)
    with pytest.raises(ConfigError, match="does not fit the dataset"):
        export_lerobot([big], ds, append=True)
    with pytest.raises(ConfigError, match="60 fps"):
        export_lerobot([a, fast], tmp_path / "mixed")
    with pytest.raises(ConfigError, match="stores depth as 'image', not 'video'"):
        export_lerobot([a], ds, append=True, depth="video")
    assert (ds / "meta/info.json").read_bytes() == before
    assert not (tmp_path / "mixed").exists()


def test_bad_outputs_and_options(sessions, tmp_path):
    a, _, _ = sessions
    ds = tmp_path / "ds"
    export_lerobot([a], ds)
    with pytest.raises(ConfigError, match="pass --append"):
        export_lerobot([a], ds)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a LeRobot dataset"):
        export_lerobot([a], other)
    with pytest.raises(ConfigError, match="--depth must be one of"):
        export_lerobot([a], tmp_path / "x", depth="png")
    with pytest.raises(ConfigError, match="--crf must be between"):
        export_lerobot([a], tmp_path / "x", crf=99)
    with pytest.raises(ConfigError, match="--task must not be empty"):
        export_lerobot([a], tmp_path / "x", task=" ")
    with pytest.raises(ConfigError, match="no session folders"):
        export_lerobot([], tmp_path / "x")
    odd = write_demo_session(tmp_path / "odd", n_frames=4, fps=29.97)
    with pytest.raises(ConfigError, match="not a whole number"):
        export_lerobot([odd], tmp_path / "x")


def test_unprocessed_session_is_processed_or_refused(tmp_path, capsys):
    from kerchief.cli import main

    raw = write_demo_session(tmp_path / "raw", n_frames=6, with_metrics=False)
    with pytest.raises(ConfigError, match=r"run `kerchief process .*raw` first"):
        export_lerobot([raw], tmp_path / "ds")
    code = main(["export", "lerobot", str(raw), "--out", str(tmp_path / "ds2"), "--no-process"])
    assert code == 2 and "kerchief process" in capsys.readouterr().err
    code = main(["export", "lerobot", str(raw), "--out", str(tmp_path / "ds"), "--json"])
    # the command processed it first; with no CAN log it has no wrist state to export
    assert (raw / "derived/metrics.parquet").exists()
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "observation.state" in err and "import can" in err
    assert not (tmp_path / "ds").exists()


def test_failure_mid_export_leaves_no_dataset_and_old_one_intact(sessions, tmp_path):
    a, b, _ = sessions
    bad = tmp_path / "bad"
    manifest = SessionManifest(
        camera=default_camera(width=64, height=48, fps=30.0, color_format="png")
    )
    with SessionWriter(bad, manifest, with_can=False) as w:
        # frames smaller than the manifest says: the reader skips each (wrong_frame_size),
        # so this session fails only once its episode is being written
        small = np.zeros((24, 32, 3), np.uint8)
        for i in range(3):
            w.write_frame(small, np.zeros((24, 32), np.uint16), host_t_ns=10**9 * (i + 1))
    pd.DataFrame({"frame_index": [0, 1, 2], "t_ns": [1, 2, 3]}).to_parquet(
        bad / "derived/metrics.parquet"
    )
    with pytest.raises(DataError, match="nothing to export"):
        export_lerobot([a, bad], tmp_path / "new")
    assert not (tmp_path / "new").exists()
    ds = tmp_path / "ds"
    export_lerobot([b], ds)
    snapshot = {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()}
    with pytest.raises(DataError):
        export_lerobot([bad], ds, append=True)
    assert {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()} == snapshot
    assert not list(tmp_path.glob(".*kerchief*"))


def test_interrupted_swap_is_reported(sessions, tmp_path):
    a, _, _ = sessions
    ds = tmp_path / "ds"
    export_lerobot([a], ds)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])  # the killed export's pid
    dead.wait()
    ds.rename(tmp_path / f".ds.{dead.pid}-old")  # killed between the swap's two renames
    with pytest.raises(ConfigError, match="rename it back"):
        export_lerobot([a], ds, append=True)


def test_depth_video_is_lerobot_log_quantization(tmp_path):
    mm = np.array([10.0, 300.0, 1000.0, 4000.0, 9999.0])
    back = dequantize_depth_mm(quantize_depth_mm(mm))
    # step of a 12-bit log code: (log(13500) - log(3510)) / 4095 * (d + 3500)
    step = (math.log(13500) - math.log(3510)) / 4095 * (mm + 3500)
    assert np.all(np.abs(back - mm) <= step / 2 + 1e-3)
    assert quantize_depth_mm(np.array([0.0]))[0] == 0
    s = write_demo_session(tmp_path / "s", n_frames=6, seed=3)
    export_lerobot([s], tmp_path / "ds", depth="video", codec="h264")
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    feat = info["features"]["observation.images.depth"]
    assert feat["dtype"] == "video" and feat["info"]["is_depth_map"] is True
    assert feat["info"]["video.depth_min"] == 0.01 and feat["info"]["video.use_log"] is True
    codes, _ = decode_video(
        tmp_path / "ds/videos/observation.images.depth/chunk-000/file-000.mp4", depth=True
    )
    truth = np.stack([quantize_depth_mm(f.depth) for f in SessionReader(s).frames()])
    np.testing.assert_array_equal(codes, truth)  # the HEVC stream is lossless
    assert info["features"]["observation.images.color"]["info"]["video.codec"] == "h264"


def test_cli_errors_are_one_line(sessions, tmp_path, capsys):
    a, _, _ = sessions
    assert main(["export", "lerobot", str(a), "--out", str(tmp_path / "ds")]) == 0
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert "observation.images.depth" not in info["features"]  # no depth by default
    capsys.readouterr()
    assert main(["export", "lerobot", str(a), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--append" in err
