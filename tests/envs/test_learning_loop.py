"""The learning loop end to end on CPU: record two short twin sessions -> export -> lerobot-train
ACT a few steps -> `kerchief eval` one short episode in kerchief/Spin-v0, the policy served
by the lerobot Python -> finite numbers, an episode that is an ordinary session, and an
evaluation page that opens in Chromium with its figures drawn."""

from __future__ import annotations

import json
import math
import re
import shutil

import pytest

from browser_pages import assert_figures_rendered, open_in_browser
from kerchief.capture.session_reader import SessionReader
from kerchief.cli import main
from kerchief.processing.process import process_session
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from lerobot_train import PYTHON, lerobot_train_act, requires_lerobot_train

pytestmark = requires_lerobot_train
WIDTH, HEIGHT = 96, 72  # small frames keep CPU training and the episode short


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """ACT trained 2 steps on an export of two 1 s twin sessions (lerobot-train's output)."""
    root = tmp_path_factory.mktemp("loop")
    cfg = TwinConfig(camera=TwinCamera(width=WIDTH, height=HEIGHT))
    sessions = []
    for seed in (1, 2):
        path = root / f"recorded_{seed}"
        record_twin_session(path, "accel", duration_s=1.0, seed=seed, config=cfg)
        process_session(path, simulate=False, write_report=False)
        sessions.append(str(path))
    assert main(["export", "lerobot", *sessions, "--out", str(root / "ds"), "--json"]) == 0
    lerobot_train_act(root / "ds", root / "run", steps=2, batch=2)
    yield root / "run"
    shutil.rmtree(root / "run", ignore_errors=True)  # the checkpoint is about 600 MB


def test_a_trained_policy_runs_in_the_env_and_is_measured(
    policy, tmp_path, capsys, requires_chromium
):
    out = tmp_path / "eval"
    code = main(["eval", "--policy", str(policy), "--episodes", "1", "--duration-s", "1",
                 "--out", str(out), "--lerobot-python", PYTHON, "--json"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    result = json.loads(captured.out)
    assert result["policy"] == "act:run"
    (episode,) = result["episodes"]
    assert episode["steps"] == 29  # 30 frames at 30 fps: the reset's and 29 steps
    for key in ("return", "reward_mean", "truth_unfolding_final", "tracking_rmse_mm"):
        assert math.isfinite(episode[key]), (key, episode)
    assert 0 < episode["reward_mean"] < 1.5
    assert episode["actions_non_finite"] == 0 and episode["safety_stop"] is None
    # the episode is a session at the policy's image size, with its commands on the bus
    reader = SessionReader(episode["session"])
    assert (reader.manifest.camera.color.width, reader.manifest.camera.color.height) == (
        WIDTH,
        HEIGHT,
    )
    assert reader.manifest.strategy.name == "act:run"
    assert sum(1 for _ in reader.can_messages()) > 1000
    page = out / "evaluation.html"
    probe, shot = open_in_browser(requires_chromium, page, tmp_path / "evaluation.png")
    assert re.search(r"success\s+0/1\b", probe["headline"], re.I), probe["headline"]
    assert_figures_rendered(probe, shot, page.read_text(), expected=3)
