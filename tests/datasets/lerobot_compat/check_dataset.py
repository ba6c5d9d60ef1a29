"""Load kerchief exports with the real ``lerobot`` and check them against their sessions.

Runs in lerobot's own virtual environment (``make lerobot-venv``: Python 3.12,
``lerobot[dataset,training]==0.7.1``), which has no kerchief in it: the truth it compares with is
read straight from the session folders (``frames.csv``, the image files, and
``derived/metrics.parquet``) with PIL and pandas.

    python check_dataset.py SPEC.json

SPEC: {"datasets": [{"root": DIR, "sessions": [SESSION, ...], "depth": "image",
                     "missing": "drop"}, ...],
       "lerobot_append": DIR or null}
Prints a JSON report; any failed check raises (non-zero exit).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local roots only: never reach the Hub

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from PIL import Image  # noqa: E402

STATE = [
    "joint_1_rad",
    "joint_2_rad",
    "motor_pos_1_rev",
    "motor_pos_2_rev",
    "motor_vel_1_rev_s",
    "motor_vel_2_rev_s",
]
ACTION = ["motor_cmd_1_rev", "motor_cmd_2_rev"]
MIN_PSNR_DB = 35.0
VALID_FEATURES = [
    "observation.state",
    "action",
    "observation.unfolding_ratio",
    "observation.area_m2",
]


def depth_gray(depth_mm: np.ndarray) -> np.ndarray:
    """--depth rgb as docs/datasets.md defines it: 1 at 0.1 m to 255 at 2.0 m, 0 invalid."""
    d = np.clip(depth_mm.astype(np.float64), 100.0, 2000.0)
    gray = 1.0 + (d - 100.0) * 254.0 / 1900.0
    return np.where(depth_mm == 0, 0.0, gray)


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0**2 / mse)


def session_truth(session: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    index = pd.read_csv(session / "frames.csv")
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet")
    return index.set_index("index"), metrics.set_index("frame_index")


def same(a, b) -> bool:
    a = np.asarray(a, dtype=np.float32).ravel()  # LeRobot gives shape-(1,) features as scalars
    b = np.asarray(b, dtype=np.float32).ravel()
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def check_dataset(
    root: Path, sessions: list[Path], depth: str, backend: str | None, missing: str = "drop"
) -> dict:
    ds = LeRobotDataset("local/kerchief_export", root=root, video_backend=backend)
    truths = [session_truth(s) for s in sessions]
    expected_frames = [len(set(i.index) & set(m.index)) for i, m in truths]
    assert ds.num_episodes == len(sessions), (ds.num_episodes, len(sessions))
    assert ds.meta.total_episodes == len(sessions)
    assert ds.num_frames == sum(expected_frames), (ds.num_frames, expected_frames)
    assert len(ds) == sum(expected_frames)

    features = set(ds.meta.features)
    for key in (
        "observation.images.color",
        "observation.state",
        "action",
        "observation.unfolding_ratio",
        "observation.area_m2",
        "capture_t_ns",
    ):
        assert key in features, f"feature {key} missing"
    if depth in ("image", "video"):
        assert "observation.images.depth" in ds.meta.depth_keys, ds.meta.depth_keys
    elif depth == "rgb":  # a camera like the colour one, not a depth map
        assert "observation.images.depth" in ds.meta.camera_keys
        assert "observation.images.depth" not in ds.meta.depth_keys, ds.meta.depth_keys
    if missing == "fill":
        assert ds.meta.features["signal_valid"]["names"] == VALID_FEATURES
    assert set(ds.meta.stats) == features, set(features) ^ set(ds.meta.stats)
    for key, st in ds.meta.stats.items():
        for s in ("min", "max", "mean", "std", "count", "q01", "q50", "q99"):
            assert s in st, f"stats of {key} lack {s}"
    assert ds.meta.stats["observation.state"]["mean"].shape == (len(STATE),)

    psnrs, depth_err = [], 0.0
    for ep, (session, (index, metrics)) in enumerate(zip(sessions, truths, strict=True)):
        ep_meta = ds.meta.episodes[ep]
        start, stop = ep_meta["dataset_from_index"], ep_meta["dataset_to_index"]
        assert stop - start == expected_frames[ep]
        for k, idx in enumerate(range(start, stop)):
            item = ds[idx]
            assert set(features) <= set(item), f"item lacks {features - set(item)}"
            assert int(item["episode_index"]) == ep and int(item["frame_index"]) == k
            assert abs(float(item["timestamp"]) - k / ds.fps) < 1e-6
            fi = int(item["session_frame_index"])
            row = metrics.loc[fi]
            assert int(item["capture_t_ns"]) == int(index.loc[fi, "host_t_ns"])
            assert same(item["observation.state"], row[STATE].to_numpy(np.float64)), (ep, k)
            assert same(item["action"], row[ACTION].to_numpy(np.float64)), (ep, k)
            assert same(item["observation.unfolding_ratio"], [row["unfolding"]]), (ep, k)
            assert same(item["observation.area_m2"], [row["area_m2"]]), (ep, k)
            truth_rgb = np.asarray(Image.open(session / index.loc[fi, "color_file"]).convert("RGB"))
            got = item["observation.images.color"]  # (3, H, W) float in [0, 1]
            assert tuple(got.shape) == (3, *truth_rgb.shape[:2]), got.shape
            got_rgb = np.rint(got.permute(1, 2, 0).numpy() * 255.0).astype(np.uint8)
            psnrs.append(psnr_db(got_rgb, truth_rgb))
            if missing == "fill":  # these sessions miss nothing: every value measured
                assert bool(item["signal_valid"].all()), (ep, k)
            if depth == "rgb":
                truth_d = np.asarray(Image.open(session / index.loc[fi, "depth_file"]))
                got = item["observation.images.depth"]  # (3, H, W) in [0, 1]
                assert tuple(got.shape) == (3, *truth_d.shape), got.shape
                got_g = np.rint(got.permute(1, 2, 0).numpy() * 255.0).astype(np.uint8)
                truth_g = np.repeat(np.rint(depth_gray(truth_d))[..., None], 3, axis=2)
                psnrs.append(psnr_db(got_g, truth_g.astype(np.uint8)))
            elif depth != "none":
                truth_d = np.asarray(Image.open(session / index.loc[fi, "depth_file"])).astype(
                    np.float64
                )
                got_d = item["observation.images.depth"].numpy()[0].astype(np.float64)  # mm
                assert got_d.shape == truth_d.shape
                if depth == "image":
                    assert np.array_equal(got_d, truth_d), "depth image is not lossless"
                else:  # 12-bit log quantization: relative error well under 1 %
                    depth_err = max(depth_err, float(np.max(np.abs(got_d - truth_d) / truth_d)))
    assert min(psnrs) > MIN_PSNR_DB, f"video PSNR {min(psnrs):.1f} dB <= {MIN_PSNR_DB}"
    if depth == "video":
        assert depth_err < 0.005, f"depth video relative error {depth_err}"

    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, num_workers=2)
    seen = 0
    for batch in loader:
        assert batch["observation.state"].shape[1:] == (len(STATE),)
        assert batch["observation.images.color"].ndim == 4
        seen += batch["index"].shape[0]
    assert seen == len(ds), (seen, len(ds))
    return {
        "root": str(root),
        "backend": ds.video_backend if hasattr(ds, "video_backend") else backend,
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "min_psnr_db": min(psnrs),
        "max_depth_rel_err": depth_err,
        "dataloader_items": seen,
    }


def lerobot_append(root: Path) -> dict:
    """LeRobot itself appends an episode to a copy of the export (needs per-episode stats)."""
    copy = root.parent / (root.name + "-lerobot-append")
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(root, copy)
    before = LeRobotDataset("local/kerchief_export", root=copy)
    n_before, f_before = before.num_episodes, before.num_frames
    feats = before.meta.features
    h, w, _ = feats["observation.images.color"]["shape"]
    del before
    ds = LeRobotDataset.resume("local/kerchief_export", root=copy)
    rng = np.random.default_rng(0)
    for _ in range(6):
        frame = {
            "observation.images.color": rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
            "observation.state": rng.random(len(STATE)).astype(np.float32),
            "action": rng.random(len(ACTION)).astype(np.float32),
            "observation.unfolding_ratio": rng.random(1).astype(np.float32),
            "observation.area_m2": rng.random(1).astype(np.float32),
            "capture_t_ns": np.array([123], dtype=np.int64),
            "session_frame_index": np.array([0], dtype=np.int64),
            "task": "appended by lerobot",
        }
        if "observation.images.depth" in feats:
            frame["observation.images.depth"] = rng.integers(300, 3000, (h, w, 1), dtype=np.uint16)
        ds.add_frame(frame)
    ds.save_episode()
    ds.finalize()
    after = LeRobotDataset("local/kerchief_export", root=copy)
    assert after.num_episodes == n_before + 1 and after.num_frames == f_before + 6
    _ = after[after.num_frames - 1]
    shutil.rmtree(copy, ignore_errors=True)
    return {"episodes": after.num_episodes, "frames": after.num_frames}


def main() -> int:
    spec = json.loads(Path(sys.argv[1]).read_text())
    report = {"datasets": []}
    for d in spec["datasets"]:
        for backend in d.get("backends", [None]):
            report["datasets"].append(
                check_dataset(
                    Path(d["root"]),
                    [Path(s) for s in d["sessions"]],
                    d.get("depth", "image"),
                    backend,
                    d.get("missing", "drop"),
                )
            )
    if spec.get("lerobot_append"):
        report["lerobot_append"] = lerobot_append(Path(spec["lerobot_append"]))
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
