"""``kerchief eval``: a policy in the twin's gymnasium environment, measured like a recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kerchief.commands import Result, add_json_flag
from kerchief.commands._numbers import SEED, duration_s, float_in, int_in
from kerchief.commands._options import add_quiet_flag

MAX_EVAL_DURATION_S = 3600.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="run a LeRobot policy (or the scripted baseline) on the twin and measure it",
        description=(
            "Run a policy in kerchief/Spin-v0 (the synthetic twin as a gymnasium environment: "
            "the export's action and observation.state, the colour image at the policy's size). "
            "Every episode is written as a twin session OUT/episode_NNN (seed SEED + N) and "
            "processed, so `kerchief process`, `report` and `export` work on it; "
            "OUT/evaluation.html shows the success rate, steady unfolding mean ± sd, t90 and "
            "every episode's curve, OUT/evaluation.json the numbers. A LeRobot policy runs in "
            "the Python that has lerobot (set it up once with `make lerobot-venv`)."
        ),
    )
    p.add_argument(
        "--policy", required=True, metavar="DIR",
        help="a LeRobot pretrained policy: what lerobot-train wrote (its --output_dir, a "
        "checkpoint or a pretrained_model folder); or scripted:accel (also scripted:throw, "
        "scripted:inject) for the paper's strategy as a scripted policy",
    )  # fmt: skip
    p.add_argument("--episodes", type=int_in(1, 10_000), default=10,
                   help="number of episodes (default 10)")  # fmt: skip
    p.add_argument(
        "--out", required=True, metavar="DIR", help="a new folder for the episodes and the page"
    )
    p.add_argument("--duration-s", type=duration_s(MAX_EVAL_DURATION_S), default=10.0,
                   help="episode length in seconds (default 10)")  # fmt: skip
    p.add_argument("--seed", type=SEED, default=0,
                   help="seed of the first episode; episode N has seed + N (default 0)")  # fmt: skip
    p.add_argument(
        "--sim-params", metavar="FIT.json",
        help="the twin's cloth from a fitted model (`kerchief sim fit`'s fit.json; default: "
        "the reference scene)",
    )  # fmt: skip
    p.add_argument(
        "--size", metavar="WxH", default=None,
        help="colour image size of the scripted policy's episodes (default 640x480); a LeRobot "
        "policy's episodes have the size it was trained on",
    )  # fmt: skip
    p.add_argument("--success-threshold", type=float_in(0.0, 2.0, lo_open=True), default=0.9,
                   help="steady unfolding mean that counts as a success (default 0.9)")  # fmt: skip
    p.add_argument("--with-sim", action="store_true",
                   help="also compare each episode with the simulator (the --sim-params model, if "
                   "given) when processing; slower (default: off)")  # fmt: skip
    p.add_argument(
        "--lerobot-python", metavar="PYTHON",
        help="the Python with lerobot that runs the policy (default: $KERCHIEF_LEROBOT_PYTHON, "
        "else this Python if it has lerobot)",
    )  # fmt: skip
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def _size(text: str | None) -> tuple[int, int] | None:
    from kerchief.errors import ConfigError

    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and 16 <= int(w) <= 4096 and 16 <= int(h) <= 4096):
        raise ConfigError(f"--size {text!r}: WIDTHxHEIGHT, each 16..4096, e.g. 640x480")
    return int(h), int(w)


def run(args: argparse.Namespace) -> Result:
    from kerchief.envs.evaluate import check_out, describe, evaluate, load_policy
    from kerchief.errors import ConfigError

    out = Path(args.out)
    check_out(out)
    size = _size(args.size)
    scripted = args.policy.startswith("scripted:")
    if size is not None and not scripted:
        raise ConfigError("--size is for scripted policies; a LeRobot policy sets the image size")
    policy = load_policy(args.policy, args.lerobot_python, out)
    quiet = args.quiet or args.json

    def show(i: int, row: dict) -> None:
        if not quiet:
            steady = row["unfolding_steady_mean"]
            text = "no steady state" if steady is None else f"steady {steady:.3f}"
            print(f"episode {i}: {text}", file=sys.stderr)

    try:
        result = evaluate(
            policy, out, args.episodes, duration_s=args.duration_s, seed=args.seed,
            size_hw=size or getattr(policy, "image_hw", (480, 640)), sim_params=args.sim_params,
            success_threshold=args.success_threshold, simulate=args.with_sim, on_episode=show,
        )  # fmt: skip
    finally:
        close = getattr(policy, "close", None)
        if close is not None:
            close()
    return Result(result, describe(result))
