"""``kerchief demo``: the main job end to end on the built-in synthetic twin."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kerchief.commands import Result, add_json_flag, add_strategy_flags
from kerchief.commands._numbers import SEED, duration_s
from kerchief.commands._options import add_quiet_flag, show_progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="record a synthetic-twin session, process it, print the summary",
        description=(
            "Record a session with the built-in synthetic twin (controller, simulated wrist on "
            "a virtual CAN bus, cloth simulator, RGB-D renderer), process it like a real one, "
            "and print the summary and where the report is."
        ),
    )
    p.add_argument("--out", default="out/demo", help="folder for the demo (default out/demo)")
    p.add_argument(
        "--duration-s", type=duration_s(3600.0), default=10.0, help="seconds to record (default 10)"
    )
    add_strategy_flags(p, params=False)
    p.add_argument(
        "--seed", type=SEED, default=0, help="seed of the twin and the simulator (default 0)"
    )
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Result:
    from tqdm import tqdm

    from kerchief.commands.process import _describe
    from kerchief.processing.demo import run_demo
    from kerchief.reports.session_report import headline_text

    bars: dict[str, tqdm] = {}
    frames_total = int(round(args.duration_s * 30))

    def bar(name: str, total: int, desc: str) -> tqdm:
        if name not in bars:  # one bar per stage, made on its first update
            bars[name] = tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, leave=False)
        return bars[name]

    def on_record(frames: int, can_messages: int, dropped: int) -> None:
        rec = bar("rec", frames_total, "recording twin")
        rec.n = frames + dropped
        rec.set_postfix(can=can_messages, dropped=dropped, refresh=False)
        rec.refresh()

    def on_frame(done: int, total: int) -> None:
        bar("proc", total, "processing").update(1)

    quiet = not show_progress(args)
    try:
        out = run_demo(
            args.out,
            duration_s=args.duration_s,
            strategy=args.strategy,
            seed=args.seed,
            on_record=None if quiet else on_record,
            on_frame=None if quiet else on_frame,
        )
    finally:
        for b in bars.values():
            b.close()
    summary = out["summary"]
    out["headline"] = headline_text(summary)
    text = _describe({k: v for k, v in summary.items() if k != "report"}, Path(out["session"]))
    # ends with where the session report is and its headline, on one line each
    text += f"\nreport: {summary.get('report', '—')}\nheadline: {out['headline']}"
    return Result(out, text)
