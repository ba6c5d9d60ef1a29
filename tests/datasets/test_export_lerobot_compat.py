"""The export loads in the real ``lerobot`` (0.7.1, its own Python 3.12 venv).

``make lerobot-venv`` builds ``.venv-lerobot`` and ``make test`` points
``KERCHIEF_LEROBOT_PYTHON`` at it. The check script (tests/lerobot_compat/check_dataset.py)
compares what ``LeRobotDataset`` returns with the session folders themselves.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.lerobot_export import export_lerobot

CHECK = Path(__file__).parent / "lerobot_compat" / "check_dataset.py"
PYTHON = os.environ.get("KERCHIEF_LEROBOT_PYTHON", "")

# make test says why it could not build that venv (no Python >= 3.12, install failed)
pytestmark = pytest.mark.skipif(
    not PYTHON or not Path(PYTHON).exists(),
    reason=os.environ.get("KERCHIEF_LEROBOT_SKIP")
    or "KERCHIEF_LEROBOT_PYTHON is unset or missing: run `make lerobot-venv` "
    "(make test sets it to .venv-lerobot/bin/python)",
)


def test_real_lerobot_loads_export_and_append(tmp_path):
    # 320x240: at smaller sizes 4:2:0 chroma alone caps PSNR near 35 dB (docs/datasets.md)
    size = {"width": 320, "height": 240}
    s1 = write_demo_session(tmp_path / "s1", n_frames=24, seed=0, drop=(3, 4), **size)
    s2 = write_demo_session(tmp_path / "s2", n_frames=18, seed=1, **size)
    s3 = write_demo_session(tmp_path / "s3", n_frames=12, seed=2, **size)
    two = tmp_path / "two"
    export_lerobot([s1, s2], two, depth="image")
    appended = tmp_path / "appended"
    export_lerobot([s1, s2], appended, depth="video")
    export_lerobot([s3], appended, append=True)
    rgb = tmp_path / "rgb"  # depth as a 3-channel camera, missing values filled
    export_lerobot([s3], rgb, depth="rgb", missing="fill")
    spec = {
        "datasets": [
            {"root": str(two), "sessions": [str(s1), str(s2)], "depth": "image"},
            {"root": str(appended), "sessions": [str(s1), str(s2), str(s3)], "depth": "video"},
            {"root": str(rgb), "sessions": [str(s3)], "depth": "rgb", "missing": "fill"},
        ],
        "lerobot_append": str(two),
    }
    spec_path = tmp_path / "spec.json"
    spec_path.write_text(json.dumps(spec))
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")}
    proc = subprocess.run(
        [PYTHON, str(CHECK), str(spec_path)], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    first, second, third = report["datasets"]
    assert (first["episodes"], first["frames"]) == (2, 22 + 18)
    assert (second["episodes"], second["frames"]) == (3, 22 + 18 + 12)
    assert min(first["min_psnr_db"], second["min_psnr_db"]) > 35.0
    assert first["max_depth_rel_err"] == 0.0  # depth images are lossless
    assert second["max_depth_rel_err"] < 0.005  # 12-bit log-quantized depth video
    assert first["dataloader_items"] == 40 and second["dataloader_items"] == 52
    assert (third["episodes"], third["frames"], third["dataloader_items"]) == (1, 12, 12)
    assert third["min_psnr_db"] > 35.0  # colour and the depth gray map alike
    assert report["lerobot_append"] == {"episodes": 3, "frames": 46}
