"""kerchief/Spin-v0: gymnasium's own checker, the export's names, rewards as process measures
them, truth as the twin wrote it, and the wrist limits holding whatever the policy sends."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env

import kerchief.envs  # noqa: F401 - registers kerchief/Spin-v0
from kerchief.capture.session_reader import SessionReader
from kerchief.control.limits import WristLimits
from kerchief.control.protocol import WristProtocol
from kerchief.datasets.lerobot_format import ACTION_COLUMNS, COLOR_KEY, STATE_COLUMNS, STATE_KEY
from kerchief.envs.baseline import ScriptedSpin
from kerchief.envs.spin import SpinEnv
from kerchief.errors import ConfigError
from kerchief.processing.process import process_session
from kerchief.twin.truth import read_truth
from kerchief.types import WristGeometry

W, H = 64, 48


def test_passes_gymnasium_check_env():
    env = gymnasium.make("kerchief/Spin-v0", duration_s=0.4, width=W, height=H)
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_spaces_are_the_exports():
    env = SpinEnv(duration_s=0.2, width=W, height=H)
    assert env.action_names == ACTION_COLUMNS
    assert env.state_names == STATE_COLUMNS
    assert env.observation_space[COLOR_KEY].shape == (H, W, 3)
    assert env.observation_space[STATE_KEY].shape == (len(STATE_COLUMNS),)
    # the motors' travel: the tendon travel on the spool
    travel_rev = WristLimits().tendon_travel_m / (2 * math.pi * WristGeometry().spool_radius_m)
    assert env.action_space.high == pytest.approx([travel_rev] * 2)
    assert env.action_space.low == pytest.approx([-travel_rev] * 2)
    with pytest.raises(ConfigError, match="reset options"):
        env.reset(seed=0, options={"sesion_dir": "x"})


def run(env: SpinEnv, policy, seed: int, **reset_options):
    """[(observation, reward, info)] of one episode (reward None at the reset)."""
    obs, info = env.reset(seed=seed, options=reset_options or None)
    policy.reset()
    steps = [(obs, None, info)]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        assert env.observation_space.contains(obs)
        steps.append((obs, reward, info))
        done = terminated or truncated
    return steps


def test_reward_is_what_process_measures_and_truth_what_the_twin_wrote(tmp_path):
    session = tmp_path / "episode"
    env = SpinEnv(duration_s=1.5, width=160, height=120)
    steps = run(env, ScriptedSpin.named("accel"), 4, session_dir=session)
    assert len(steps) == env._run.n_frames
    process_session(session, simulate=False, write_report=False)
    metrics = pd.read_parquet(session / "derived/metrics.parquet").set_index("frame_index")
    truth = read_truth(session)
    delivered = truth.index[truth["delivered"] == 1]
    assert len(metrics) == len(delivered)
    # frame k of the episode is the k-th delivered frame of the session
    compared = 0
    for row, k in enumerate(delivered):
        _, reward, info = steps[k]
        assert info["truth_unfolding"] == pytest.approx(truth.loc[k, "unfolding"], abs=1e-12)
        if reward is None or not info["measured"]:
            continue
        assert reward == pytest.approx(metrics.iloc[row]["unfolding"], abs=1e-9), k
        compared += 1
    assert compared > 0.8 * len(delivered)
    # the measured reward is not the truth: it carries the camera and segmenter's errors
    rewards = np.array([r for _, r, i in steps[1:] if i["measured"]])
    truths = np.array([i["truth_unfolding"] for _, r, i in steps[1:] if i["measured"]])
    assert 0 < np.mean(np.abs(rewards - truths)) < 0.15


class Wild:
    """Commands far past the tendon travel, flipping every frame, and a NaN now and then."""

    name = "wild"

    def reset(self) -> None:
        self.k = 0

    def act(self, observation):
        self.k += 1
        if self.k % 7 == 0:
            return np.array([np.nan, 0.0], np.float32)
        sign = 1.0 if self.k % 2 else -1.0
        return np.array([50.0 * sign, -50.0 * sign], np.float32)


def motor_commands(session) -> dict[int, np.ndarray]:
    """Motor -> (t_s, position rev) of every position command on the session's CAN log."""
    protocol, out = WristProtocol(), {1: [], 2: []}
    for msg in SessionReader(session).can_messages():
        values = protocol.decode(msg) or {}
        for i in (1, 2):
            if f"motor_cmd_{i}" in values:
                out[i].append((msg.timestamp, values[f"motor_cmd_{i}"]))
    return {i: np.array(v) for i, v in out.items()}


def test_wrist_limits_hold_whatever_the_policy_sends(tmp_path):
    env = SpinEnv(duration_s=1.0, width=W, height=H)
    steps = run(env, Wild(), 2, session_dir=tmp_path / "wild")
    info = steps[-1][2]
    assert info["commands_clipped"] > 0
    assert info["clip_counts"]["tendon_travel"] > 0
    assert info["clip_counts"]["motor_acceleration"] + info["clip_counts"]["motor_velocity"] > 0
    assert info["actions_non_finite"] == len(steps[1:]) // 7
    assert info["safety_stop"] is None
    # what went to the motors (decoded from the recorded bus): inside the travel, and no
    # faster than the velocity limit between two control cycles
    lim, g = WristLimits(), WristGeometry()
    travel_rev = lim.tendon_travel_m / (2 * math.pi * g.spool_radius_m)
    for i, cmd in motor_commands(tmp_path / "wild").items():
        assert len(cmd) > 400, i  # 500 Hz for a second
        assert np.abs(cmd[:, 1]).max() <= travel_rev + 1e-3, i
        # cycles between two commands the capture kept (it drops a few, and jitters ~0.05 ms)
        cycles = np.maximum(np.round(np.diff(cmd[:, 0]) / 0.002), 1)
        speed = np.abs(np.diff(cmd[:, 1])) / (cycles * 0.002)
        assert speed.max() <= lim.motor_velocity_rev_s * 1.01, i
        assert np.abs(cmd[:, 1]).max() > 0.9 * travel_rev, i  # the policy did push them there
