"""``kerchief eval``: run a policy in ``kerchief/Spin-v0`` and measure it as sessions are measured.

Each episode is written as a twin session (``OUT/episode_NNN``, seed ``seed + N``), then
processed (:func:`~kerchief.processing.process.process_session`, so its steady unfolding
and t90 are those ``kerchief process`` reports), and all of them go on one evaluation page
(``OUT/evaluation.html``, the experiment report of :mod:`kerchief.reports.experiment`:
success rate at the threshold, steady unfolding mean ± sd, t90, per-episode curves), with
``OUT/evaluation.json`` holding per episode the return, the clipped commands and the summary.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from kerchief.envs.spin import SpinEnv
from kerchief.errors import ConfigError
from kerchief.fileio.atomic import atomic_write_json
from kerchief.jsonable import to_jsonable
from kerchief.reports.html import fmt_reached, fmt_t90, mean_sd

SCRIPTED_PREFIX = "scripted:"
MAX_EPISODES = 10_000


class Policy(Protocol):
    name: str

    def reset(self) -> None: ...

    def act(self, observation: dict) -> np.ndarray: ...


def check_out(out: Path) -> None:
    """``--out`` must be a new or empty folder (episodes are never written over)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"--out {out}: exists and is not empty; name a new folder")


def run_episode(env: SpinEnv, policy: Policy, seed: int, session_dir: Path) -> dict[str, Any]:
    """One episode, written to ``session_dir``; its return and counts."""
    obs, info = env.reset(seed=seed, options={"session_dir": session_dir, "policy": policy.name})
    policy.reset()
    rewards, truth = [], [info["truth_unfolding"]]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        rewards.append(reward)
        truth.append(info["truth_unfolding"])
        done = terminated or truncated
    return {
        "session": str(session_dir),
        "seed": seed,
        "steps": len(rewards),
        "return": float(np.sum(rewards)),
        "reward_mean": float(np.mean(rewards)) if rewards else math.nan,
        "truth_unfolding_final": float(truth[-1]),
        "commands_clipped": info["commands_clipped"],
        "clip_counts": info["clip_counts"],
        "actions_non_finite": info["actions_non_finite"],
        "safety_stop": info["safety_stop"],
    }


def evaluate(
    policy: Policy,
    out_dir: str | os.PathLike,
    episodes: int,
    *,
    duration_s: float = 10.0,
    seed: int = 0,
    size_hw: tuple[int, int] = (480, 640),
    sim_params: Any = None,
    success_threshold: float = 0.9,
    simulate: bool = False,
    on_episode: Callable[[int, dict], None] | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` and write sessions, the page and the table into
    ``out_dir`` (which :func:`check_out` accepted)."""
    from kerchief.processing.process import process_session
    from kerchief.reports.experiment import write_experiment_report

    if not (isinstance(episodes, int) and 1 <= episodes <= MAX_EPISODES):
        raise ConfigError(f"--episodes must be an integer in 1..{MAX_EPISODES}, got {episodes}")
    if not 0.0 < success_threshold <= 2.0:
        raise ConfigError(f"--success-threshold must be within (0, 2], got {success_threshold}")
    out = Path(out_dir)
    env = SpinEnv(duration_s=duration_s, width=size_hw[1], height=size_hw[0], sim_params=sim_params)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for i in range(episodes):
            row = run_episode(env, policy, seed + i, out / f"episode_{i:03d}")
            model = {"sim_params": sim_params} if simulate and sim_params is not None else {}
            summary = process_session(row["session"], simulate=simulate, **model)
            row.update(
                unfolding_steady_mean=summary.get("unfolding_steady_mean"),
                t90_s=summary.get("t90_s"),
                t90_reason=summary.get("t90_reason"),  # why it is null: not reached
                tracking_rmse_mm=summary.get("tracking_rmse_mm"),
            )
            rows.append(row)
            if on_episode is not None:
                on_episode(i, row)
    finally:
        env.close()
    page = write_experiment_report(
        [r["session"] for r in rows], out, success_threshold=success_threshold,
        stem="evaluation", title=f"Evaluation of {policy.name}",
    )  # fmt: skip
    steady = _values(rows, "unfolding_steady_mean")
    t90 = _mean_sd(_values(rows, "t90_s"))  # of the t90s reached; the others counted
    t90["not_reached"] = len(rows) - t90["n"]
    result = {
        "policy": policy.name,
        "episodes": rows,
        "success_threshold": success_threshold,
        "success_rate": float(np.mean(np.nan_to_num(steady, nan=-1.0) >= success_threshold)),
        "unfolding_steady_mean": _mean_sd(steady),
        "t90_s": t90,
        "html": page["html"],
        "sessions_table": page.get("sessions_table"),
    }
    atomic_write_json(out / "evaluation.json", to_jsonable(result))
    result["json"] = str(out / "evaluation.json")
    return result


def _values(rows: list[dict], key: str) -> np.ndarray:
    """A column of the episode rows, None (not reached, no steady state) as NaN."""
    return np.array([math.nan if r[key] is None else r[key] for r in rows], dtype=float)


def _mean_sd(values: np.ndarray) -> dict[str, float | int | None]:
    mean, sd, n = mean_sd(values)
    return {"mean": mean, "sd": sd, "n": n}


def describe(result: dict[str, Any]) -> str:
    s = result["unfolding_steady_mean"]
    steady = "no steady state" if s["mean"] is None else f"{100 * s['mean']:.1f}%"
    if s["sd"] is not None:
        steady += f" ± {100 * s['sd']:.1f}"
    lines = [
        f"{result['policy']}: {len(result['episodes'])} episodes, success "
        f"{result['success_rate']:.0%} (steady mean ≥ {result['success_threshold']:.0%}), "
        f"steady unfolding {steady}, t90 {fmt_reached(r['t90_s'] for r in result['episodes'])}",
    ]
    lines += [
        f"  episode {i}: seed {r['seed']}, return {r['return']:.1f}, steady "
        + ("none" if r["unfolding_steady_mean"] is None else f"{r['unfolding_steady_mean']:.3f}")
        + f", t90 {fmt_t90(r)}, clipped commands {r['commands_clipped']}"
        for i, r in enumerate(result["episodes"])
    ]
    lines.append(f"page: {result['html']}")
    lines.append(f"table: {result['json']}")
    return "\n".join(lines)


def load_policy(spec: str, python: str | None, out: Path, fps: float = 30.0):
    """``scripted:accel`` (the baseline, :mod:`kerchief.envs.baseline`) or a LeRobot
    pretrained policy folder (run by the lerobot Python, its log in ``out``)."""
    if spec.startswith(SCRIPTED_PREFIX):
        from kerchief.envs.baseline import ScriptedSpin

        return ScriptedSpin.named(spec[len(SCRIPTED_PREFIX) :] or "accel", fps=fps)
    from kerchief.datasets.lerobot_export import DEFAULT_TASK
    from kerchief.envs.lerobot_policy import LeRobotPolicy, lerobot_python, pretrained_dir

    pretrained_dir(spec), lerobot_python(python)  # refused before anything is written
    out.mkdir(parents=True, exist_ok=True)
    return LeRobotPolicy(spec, python, log_path=out / "policy_server.log", task=DEFAULT_TASK)
