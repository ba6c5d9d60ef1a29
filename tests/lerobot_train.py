"""Run lerobot's own ``lerobot-train`` as a user would (docs/datasets.md), for the tests that
train: CPU, no pretrained weights, no network. ``make test`` sets KERCHIEF_LEROBOT_PYTHON to
the lerobot venv (``make lerobot-venv``); without it these tests skip with the reason."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

PYTHON = os.environ.get("KERCHIEF_LEROBOT_PYTHON", "")
TRAIN = Path(PYTHON).parent / "lerobot-train" if PYTHON else Path("lerobot-train")

requires_lerobot_train = pytest.mark.skipif(
    not PYTHON or not TRAIN.exists(),
    reason=os.environ.get("KERCHIEF_LEROBOT_SKIP")
    or "KERCHIEF_LEROBOT_PYTHON is unset or its venv has no lerobot-train: run `make "
    "lerobot-venv` (lerobot[dataset,training]; make test sets it to .venv-lerobot/bin/python)",
)


def lerobot_train_act(dataset: Path, out: Path, steps: int, batch: int) -> str:
    """Train ACT on ``dataset`` into ``out``; asserts it ended; returns its log."""
    cmd = [
        str(TRAIN),
        "--dataset.repo_id=local/kerchief",
        f"--dataset.root={dataset}",
        "--policy.type=act",
        "--policy.pretrained_backbone_weights=null",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--steps={steps}",
        f"--batch_size={batch}",
        "--log_freq=1",
        "--num_workers=0",
        "--trackio.enable=false",
        f"--output_dir={out}",
    ]
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_HOME": str(out.parent / "hf"),
    }
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "End of training" in log, log[-4000:]
    return log
