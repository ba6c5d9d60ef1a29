"""``kerchief demo``: the most complete main job on the built-in synthetic twin."""

from __future__ import annotations

import argparse

import numpy as np

from kerchief.commands import Result, add_json_flag
from kerchief.control.strategies import STRATEGIES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the main job on the built-in synthetic twin",
        description="Run kerchief's main job end to end on the built-in synthetic twin.",
    )
    p.add_argument("--out", default="out/demo", help="folder for the demo's outputs")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Result:
    t = np.linspace(0.0, 10.0, 1001)
    rows = []
    for name, cls in STRATEGIES.items():
        s = cls()
        rows.append(
            {
                "strategy": name,
                "final_radius_m": float(s.radius_m(t)[-1]),
                "final_speed_rev_s": float(s.speed_rad_s(t)[-1] / (2 * np.pi)),
            }
        )
    text = "\n".join(
        f"{r['strategy']:>7}: R={r['final_radius_m'] * 100:.2f} cm, V={r['final_speed_rev_s']:.2f} rev/s"
        for r in rows
    )
    return Result({"strategies": rows}, "drive profiles at t = 10 s\n" + text)
