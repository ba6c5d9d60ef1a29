"""An export trains real LeRobot policies: ``lerobot-train`` with ACT and Diffusion on a twin
session.

Runs lerobot's own ``lerobot-train`` (``make lerobot-venv``: ``lerobot[dataset,training,diffusion]``,
Python >= 3.12; ``make test`` sets ``KERCHIEF_LEROBOT_PYTHON``) on CPU, with no pretrained
weights and no network: one epoch, so that every exported frame reaches the model once (a
single NaN row makes every loss after it NaN). Checked: training ends, each step logs a
finite loss, and the policy took the visual inputs it should (from its saved config).
Diffusion (a small U-Net, so a CPU step stays short) trains a few steps with a finite loss.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest

from kerchief.cli import main
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from lerobot_train import lerobot_train, lerobot_train_act, requires_lerobot_train

BATCH = 2
WIDTH, HEIGHT = 160, 120  # small frames keep a CPU step around a second

pytestmark = requires_lerobot_train
STEP_LINE = re.compile(r"\bstep:(\d+)\b.*?\bloss:(\S+)")


def train_act(dataset: Path, out: Path, steps: int) -> tuple[list[float], dict]:
    """lerobot-train ACT as a user would (docs/datasets.md); (losses by step, input_features)."""
    log = lerobot_train_act(dataset, out, steps, BATCH)
    losses = {int(s): float(v) for s, v in STEP_LINE.findall(log)}
    config = out / f"checkpoints/{steps:06d}/pretrained_model/config.json"
    features = json.loads(config.read_text())["input_features"]
    shutil.rmtree(out)  # the checkpoint is about 600 MB
    assert sorted(losses) == list(range(1, steps + 1)), log[-4000:]
    return [losses[k] for k in sorted(losses)], features


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """A 1 s twin session: its first camera frame comes before the first CAN sample."""
    path = tmp_path_factory.mktemp("twin") / "session"
    config = TwinConfig(camera=TwinCamera(width=WIDTH, height=HEIGHT))
    record_twin_session(path, "accel", duration_s=1.0, seed=0, config=config)
    return path


def export(twin: Path, out: Path, *options: str) -> dict:
    code = main(["export", "lerobot", str(twin), "--out", str(out), "--json", *options])
    assert code == 0
    info = json.loads((out / "meta/info.json").read_text())
    return info


def visual(features: dict) -> dict:
    return {k: f["shape"] for k, f in features.items() if f["type"] == "VISUAL"}


def test_act_trains_on_the_default_export(twin, tmp_path, capsys):
    info = export(twin, tmp_path / "ds")
    capsys.readouterr()
    steps = math.ceil(info["total_frames"] / BATCH)  # one epoch: every frame once
    losses, features = train_act(tmp_path / "ds", tmp_path / "run", steps)
    assert all(math.isfinite(x) for x in losses), losses
    assert visual(features) == {"observation.images.color": [3, HEIGHT, WIDTH]}
    assert features["observation.state"]["shape"] == [6]
    print("default export, ACT losses:", [round(x, 3) for x in losses])


def test_act_trains_with_depth_as_a_second_camera(twin, tmp_path, capsys):
    info = export(twin, tmp_path / "ds", "--depth", "rgb")
    capsys.readouterr()
    steps = math.ceil(info["total_frames"] / BATCH)
    losses, features = train_act(tmp_path / "ds", tmp_path / "run", steps)
    assert all(math.isfinite(x) for x in losses), losses
    assert visual(features) == {
        "observation.images.color": [3, HEIGHT, WIDTH],
        "observation.images.depth": [3, HEIGHT, WIDTH],
    }
    print("--depth rgb export, ACT losses:", [round(x, 3) for x in losses])


def test_diffusion_trains_on_the_default_export(twin, tmp_path, capsys):
    """The Diffusion policy as docs/datasets.md gives it, with a small U-Net (the default one
    has 263 M parameters: minutes per CPU step): it needs diffusers (the venv's diffusion
    extra) and, without downloads, no pretrained backbone."""
    export(twin, tmp_path / "ds")
    capsys.readouterr()
    small = ["--policy.type=diffusion", "--policy.down_dims=[32,64,128]",
             "--policy.diffusion_step_embed_dim=32"]  # fmt: skip
    log = lerobot_train(tmp_path / "ds", tmp_path / "run", 2, BATCH, small, checkpoint=False)
    losses = [float(v) for _, v in STEP_LINE.findall(log)]
    assert len(losses) == 2 and all(math.isfinite(x) for x in losses), log[-4000:]
    print("default export, Diffusion losses:", [round(x, 3) for x in losses])
