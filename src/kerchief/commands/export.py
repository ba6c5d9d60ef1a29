"""``kerchief export lerobot|table``: sessions -> a LeRobot v3.0 dataset or one metrics table."""

from __future__ import annotations

import argparse
import sys

from kerchief.commands import Result, add_json_flag
from kerchief.commands._numbers import int_in
from kerchief.commands._options import add_quiet_flag, show_progress
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    exp = sub.add_parser(
        "export", help="export sessions for learning and analysis", description=__doc__
    )
    esub = exp.add_subparsers(dest="export_command", metavar="EXPORT_COMMAND", required=True)

    p = esub.add_parser(
        "lerobot",
        help="write sessions as episodes of a LeRobot v3.0 dataset",
        description="Write each session as one episode of a LeRobot v3.0 dataset (color video, "
        "depth, joint/motor state, motor commands as action, unfolding and area, capture "
        "time). Sessions without derived/metrics.parquet are processed first.",
    )
    p.add_argument("sessions", nargs="+", metavar="DIR", help="session folders, one episode each")
    p.add_argument("--out", required=True, metavar="DATASET", help="dataset folder")
    p.add_argument("--task", default=None, help="task text of these episodes")
    p.add_argument(
        "--depth",
        choices=("none", "rgb", "image", "video"),
        default=None,
        help="none (default for a new dataset: LeRobot's image policies train as they are); "
        "rgb: an 8-bit 3-channel depth video that image policies take as another camera; "
        "image: the depth map as lossless 16-bit PNG in mm; video: LeRobot's 12-bit "
        "log-quantized depth video (image and video are 1-channel: not for RGB backbones)",
    )
    p.add_argument(
        "--missing",
        choices=("drop", "fill"),
        default=None,
        help="frames without a valid state, action, unfolding or area: drop leaves them out "
        "(default for a new dataset); fill holds the last valid value and adds signal_valid",
    )
    p.add_argument(
        "--codec", choices=("av1", "h264"), default=None,
        help="color video codec (default av1 for a new dataset, an appended one keeps its own)",
    )  # fmt: skip
    p.add_argument(
        "--crf",
        type=int_in(0, 63),
        default=None,
        help="color video quality, lower is better and larger (default LeRobot's 30 for a new "
        "dataset, an appended one keeps its own)",
    )
    p.add_argument(
        "--append", action="store_true",
        help="add the sessions to an existing dataset (from the same rig: DBC, signals, spool, "
        "geometry)",
    )  # fmt: skip
    p.add_argument(
        "--skip-bad", action="store_true",
        help="leave out a session that cannot be exported (listed with the reason under "
        "skipped) instead of refusing the whole export",
    )  # fmt: skip
    p.add_argument(
        "--no-process",
        action="store_true",
        help="refuse sessions without derived/metrics.parquet instead of processing them",
    )
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=cmd_lerobot)

    p = esub.add_parser(
        "table",
        help="every session's per-frame metrics in one parquet table",
        description="Concatenate the sessions' derived/metrics.parquet with session columns.",
    )
    p.add_argument("sessions", nargs="+", metavar="DIR", help="session folders")
    p.add_argument("--out", required=True, metavar="FILE.parquet", help="the table file (required)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.add_argument("--no-process", action="store_true", help="refuse unprocessed sessions")
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=cmd_table)


def _say(args: argparse.Namespace):
    """Progress lines on stderr ("export: ..."); None with --quiet or --json."""
    if not show_progress(args):
        return None

    def say(text: str) -> None:
        print(f"export: {text}", file=sys.stderr, flush=True)

    return say


def _processed(args: argparse.Namespace, skipped: list | None = None) -> list[str]:
    """Process the sessions that have no metrics yet, unless --no-process; returns those.
    With ``skipped`` (--skip-bad) a session that fails to process is noted there instead."""
    from kerchief.errors import KerchiefError
    from kerchief.processing.process import process_unprocessed

    if args.no_process:
        return []
    say = _say(args)
    tell = None if say is None else (lambda d: say(f"processing {d} (not processed yet)"))
    done = []
    for d in args.sessions:
        try:
            done += process_unprocessed([d], progress=tell)
        except KerchiefError as exc:
            if skipped is None:
                raise
            skipped.append({"session": str(d), "reason": " ".join(str(exc).split())})
    return done


def _episode_progress(args: argparse.Namespace):
    say, seen = _say(args), set()
    if say is None:
        return None

    def on_frame(session: str, frames: int) -> None:
        if session not in seen:  # one line per episode, not one per frame
            seen.add(session)
            say(f"writing the episode of {session}")

    return on_frame


def cmd_lerobot(args: argparse.Namespace) -> Result:
    from kerchief.datasets.lerobot_export import DEFAULT_TASK, export_lerobot

    skipped: list[dict[str, str]] = []
    processed = _processed(args, skipped if args.skip_bad else None)
    failed = {s["session"] for s in skipped}
    sessions = [d for d in args.sessions if str(d) not in failed]
    if not sessions:
        raise ConfigError(f"no session can be exported; the first refused: {skipped[0]['reason']}")
    summary = export_lerobot(
        sessions,
        args.out,
        task=args.task if args.task is not None else DEFAULT_TASK,
        depth=args.depth,
        codec=args.codec,
        crf=args.crf,
        append=args.append,
        missing=args.missing,
        on_frame=_episode_progress(args),
        skip_bad=args.skip_bad,
    )
    summary["processed_now"] = processed
    summary["skipped"] = skipped + summary["skipped"]
    lines = [
        f"{summary['out']}: {summary['total_episodes']} episodes, {summary['total_frames']} frames "
        f"at {summary['fps']} fps (added {summary['episodes_added']}; depth {summary['depth']}, "
        f"video {summary['codec']}, missing signals: {summary['missing']})"
    ]
    for s in summary["sessions"]:
        how = "left out" if summary["missing"] == "drop" else "filled"
        note = f", {how}: {s['missing_frames']}" if s["missing_frames"] else ""
        lines.append(f"  episode {s['episode_index']}: {s['session']} ({s['frames']} frames{note})")
    for s in summary["skipped"]:
        lines.append(f"  skipped {s['session']}: {s['reason']}")
    return Result(summary, "\n".join(lines))


def cmd_table(args: argparse.Namespace) -> Result:
    from kerchief.datasets.table_export import export_table

    processed = _processed(args)
    summary = export_table(args.sessions, args.out, overwrite=args.overwrite)
    summary["processed_now"] = processed
    return Result(
        summary,
        f"{summary['out']}: {summary['rows']} rows from {len(summary['sessions'])} sessions",
    )
