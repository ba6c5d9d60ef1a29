"""``kerchief process`` (one session) and ``kerchief batch`` (many, in parallel, resumable)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kerchief.commands import Result, add_json_flag
from kerchief.commands._numbers import int_in
from kerchief.commands._options import (
    add_processing_options,
    add_quiet_flag,
    add_t90_flag,
    check_address,
    options_from_args,
    show_progress,
)
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "process",
        help="process one recorded session into metrics, summary and report",
        description=(
            "Segment and measure every frame of a session, align the wrist log, run the "
            "simulator on the decoded commands, and write derived/metrics.parquet, "
            "derived/masks/, derived/summary.json and derived/report/report.html."
        ),
    )
    p.add_argument("session", help="session folder (as written by 'kerchief record')")
    add_processing_options(p)
    add_t90_flag(p)
    p.add_argument("--rrd", action="store_true", help="also write derived/session.rrd for Rerun")
    p.add_argument("--no-report", action="store_true", help="skip the HTML/PNG report")
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run_process)

    b = sub.add_parser(
        "batch",
        help="process many sessions in parallel (resumable)",
        description=(
            "Process many sessions with a process pool. A broken session is reported and "
            "the rest go on; with --resume a session whose outputs match its inputs is skipped. "
            "Writes a summary table across sessions (parquet and CSV) and, beside it, the "
            "experiment report page (as kerchief report)."
        ),
    )
    b.add_argument("sessions", nargs="+", help="session folders")
    add_processing_options(b)
    add_t90_flag(b)
    b.add_argument(
        "--jobs",
        type=int_in(1, 1024),
        default=1,
        help="parallel worker processes (default 1); with --executor ray, the CPUs of the local Ray cluster (default: all)",
    )
    b.add_argument(
        "--resume", action="store_true", help="skip sessions already processed with the same inputs"
    )
    b.add_argument(
        "--table",
        default=None,
        metavar="STEM",
        help="path stem of the summary table (STEM.parquet, STEM.csv) and of the report page "
        "beside it (STEM.html); default: batch_summary in the sessions' common parent folder; "
        "existing files there that are no kerchief batch table are refused",
    )
    b.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local process pool (default) or ray (needs kerchief[ray]; see docs/ray.md)",
    )
    b.add_argument(
        "--address",
        help="Ray cluster address (auto: the running cluster; none: start a local one)",
    )
    add_quiet_flag(b)
    add_json_flag(b)
    b.set_defaults(func=run_batch)


def _progress_bar(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, leave=False)


def run_process(args: argparse.Namespace) -> Result:
    from kerchief.processing.process import process_session
    from kerchief.processing.resume import inputs_hash, remove_stale_temp_files

    session = Path(args.session)
    if not session.is_dir():
        raise ConfigError(f"{session}: no such session folder")
    options = options_from_args(args).to_dict()
    bar = None

    def on_frame(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = _progress_bar(total, session.name)
        bar.update(1)

    remove_stale_temp_files(session)
    try:
        summary = process_session(
            session,
            inputs_hash=inputs_hash(session, options),
            write_report=not args.no_report,
            rrd=args.rrd,
            on_frame=on_frame if show_progress(args) else None,
            **options,
        )
    finally:
        if bar is not None:
            bar.close()
    return Result(summary, _describe(summary, session))


def _fmt(value, spec: str = ".3f") -> str:
    return "—" if value is None else format(value, spec)


def _describe(s: dict, session: Path) -> str:
    from kerchief.reports.html import fmt_t90

    sim, cmp = s.get("sim", {}), s.get("comparison", {})
    lines = [
        f"session {session}: {s['frames_used']}/{s['frames']} frames used",
        f"  unfolding steady mean {_fmt(s['unfolding_steady_mean'])}, CV {_fmt(s['unfolding_cv'], '.2%') if s['unfolding_cv'] is not None else '—'}, t90 {fmt_t90(s)}",
        f"  fingertip tracking RMSE {_fmt(s['tracking_rmse_mm'], '.2f')} mm, R² {_fmt(s['tracking_r2'], '.4f')}",
        f"  simulator: steady mean {_fmt(sim.get('unfolding_steady_mean'))}, t90 {fmt_t90(sim)}; "
        f"RMSE vs measured {_fmt(cmp.get('unfolding_rmse'))}, correlation {_fmt(cmp.get('correlation'))}",
    ]
    if s.get("problems"):
        lines.append(f"  problems: {len(s['problems'])} (see summary.json)")
    if s.get("report"):
        lines.append(f"  report: {s['report']}")
    return "\n".join(lines)


def _default_table(sessions: list[str]) -> Path:
    """``batch_summary`` beside the sessions (their common parent), not in whatever folder
    the command happened to run from."""
    import os

    parents = [str(Path(d).resolve().parent) for d in sessions]
    return Path(os.path.commonpath(parents)) / "batch_summary"


def run_batch(args: argparse.Namespace) -> Result:
    from tqdm import tqdm

    from kerchief.batch.run import check_table_target, write_batch_table
    from kerchief.batch.run import run_batch as batch
    from kerchief.processing.process import process_session
    from kerchief.reports.experiment import write_batch_report

    for d in args.sessions:
        if not Path(d).is_dir():
            raise ConfigError(f"{d}: no such session folder")
    options = options_from_args(args).to_dict()
    stem = Path(args.table) if args.table is not None else _default_table(args.sessions)
    check_table_target(stem)

    def progress(it):
        return tqdm(it, total=len(args.sessions), desc="sessions", unit="session", file=sys.stderr)

    check_address(args)
    if args.executor == "ray":
        from kerchief.batch.ray_tasks import run_batch_ray

        if args.jobs < 1:
            raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
        result = run_batch_ray(
            args.sessions,
            process_session,
            options,
            resume=args.resume,
            progress=progress if show_progress(args) else None,
            address=args.address,
            num_cpus=args.jobs if args.jobs > 1 else None,
        )
    else:
        result = batch(
            args.sessions,
            process_session,
            options,
            jobs=args.jobs,
            resume=args.resume,
            progress=progress if show_progress(args) else None,
        )
    parquet, csv = write_batch_table(result, stem)
    ok = [o.session for o in result.outcomes if o.status in ("done", "skipped")]
    report = write_batch_report(ok, stem)
    data = result.to_dict()
    data["table"] = {"parquet": str(parquet), "csv": str(csv)}
    data["report"] = report
    text = result.table().drop(columns=["error"]).to_string(index=False)
    for failure in result.failed:
        text += f"\nFAILED {failure.session}: {failure.error}"
    text += f"\ntable: {parquet} and {csv}"
    text += f"\nreport: {report.get('html') or 'not written: ' + report['error']}"
    return Result(data, text, exit_code=1 if result.failed else 0)
