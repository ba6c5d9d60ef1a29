"""``kerchief report``: one HTML page across processed sessions (kerchief.reports.experiment)."""

from __future__ import annotations

import argparse

from kerchief.commands import Result, add_json_flag
from kerchief.commands._options import add_quiet_flag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="one HTML page across processed sessions, grouped by strategy",
        description=(
            "Read processed sessions (summary.json, metrics.parquet) and write OUT/experiment.html: "
            "per group n, steady unfolding mean ± sd, CV, t90, success rate, tracking RMSE, "
            "the simulator's prediction and measured − simulated; unfolding curves with a "
            "mean ± sd band, the strategy comparison, links to each session's report. The group "
            "and session tables go beside it as CSV and parquet."
        ),
    )
    p.add_argument("sessions", nargs="+", help="processed session folders")
    p.add_argument("--out", required=True, help="folder for the page and its tables")
    p.add_argument(
        "--group-by",
        metavar="FIELD",
        help="dotted field of session.json or summary.json to group by, e.g. strategy.params.tk_s "
        "or options.segmenter (default: the strategy's name)",
    )
    p.add_argument(
        "--success-threshold",
        type=float,
        default=0.9,
        help="steady unfolding mean that counts as a success (default 0.9)",
    )
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Result:
    from kerchief.reports.experiment import describe, write_experiment_report

    out = write_experiment_report(
        args.sessions,
        args.out,
        group_by=args.group_by,
        success_threshold=args.success_threshold,
    )
    return Result(out, describe(out))
