"""The experiment report: one HTML page across processed sessions, grouped by strategy.

Per group (the manifest's strategy, or any manifest/summary field): n, steady unfolding
mean ± sd, CV mean ± sd, t90, success rate (steady mean ≥ a threshold), tracking RMSE, the
simulator's steady mean and measured − simulated; overlaid unfolding curves with a mean ± sd
band, the paper's experiment-vs-model comparison, and the sessions with links to their own
reports. The group and session tables are written beside the page as CSV and parquet.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.capture.manifest import read_manifest
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.atomic import atomic_path
from kerchief.fileio.safe_io import check_regular, confined, escaped, parse_json, read_input
from kerchief.reports.experiment_plots import (
    GroupCurves,
    plot_comparison,
    plot_overlay,
    plot_steady_bars,
    resample,
    time_grid,
)
from kerchief.reports.html import (
    Raw,
    card,
    esc,
    figure_html,
    finite,
    fmt_mean_sd,
    fmt_num,
    fmt_pct,
    fmt_pp,
    fmt_reached,
    fmt_reached_stats,
    fmt_t90,
    mean_sd,
    page,
    table,
)

SUCCESS_THRESHOLD = 0.9
UNUSABLE_FLAGS = ("empty_mask", "no_valid_depth")  # as in pipeline.process: no usable area
# (column, how the mean ± sd is shown) of the group table, from the session table's columns
GROUPED = {
    "unfolding_steady_mean": dict(spec=".1f", unit="%", scale=100),
    "unfolding_cv": dict(spec=".2f", unit="%", scale=100),
    "t90_s": dict(spec=".2f", unit="s"),
    "tracking_rmse_mm": dict(spec=".2f", unit="mm"),
    "sim_unfolding_steady_mean": dict(spec=".1f", unit="%", scale=100),
    "steady_mean_diff": dict(spec="+.1f", unit="pp", scale=100),
}


@dataclass
class Session:
    path: Path
    group: str
    strategy: str
    summary: dict[str, Any]
    curves: pd.DataFrame  # t_s, unfolding (unusable frames NaN), sim_unfolding
    report: Path | None


def _lookup(data: Any, field: str) -> tuple[bool, Any]:
    for part in field.split("."):
        if not isinstance(data, dict) or part not in data:
            return False, None
        data = data[part]
    return True, data


def group_value(field: str, manifest: dict, summary: dict, session: Path) -> str:
    """``field`` (dotted; ``manifest.``/``summary.`` prefix optional) of one session, as text."""
    head, _, rest = field.partition(".")
    if head in ("manifest", "summary") and rest:
        candidates = [(manifest if head == "manifest" else summary, rest)]
    else:
        candidates = [(manifest, field), (summary, field)]
    for data, key in candidates:
        found, value = _lookup(data, key)
        if found:
            break
    else:
        raise ConfigError(
            f"--group-by {field}: no such field in {session}'s session.json or summary.json"
        )
    if isinstance(value, float):
        return f"{value:g}"
    return json.dumps(value) if isinstance(value, dict | list) else str(value)


def load_session(session_dir: str | os.PathLike, group_by: str | None = None) -> Session:
    """A processed session's summary, curves and manifest; DataError when it is not processed."""
    path = Path(session_dir)
    if not path.is_dir():
        raise ConfigError(f"{path}: no such session folder")
    confined(path, "derived")
    summary_path = confined(path, "derived/summary.json")
    metrics_path = confined(path, "derived/metrics.parquet")
    if not summary_path.is_file() or not metrics_path.is_file():
        raise DataError(f"{path}: not processed yet; run `kerchief process {path}` first")
    why = check_regular(metrics_path, "derived/metrics.parquet")
    if why:
        raise DataError(f"{path}: {why}; run `kerchief process {path}` again")
    summary = parse_json(read_input(summary_path, "JSON"), f"{summary_path}")
    try:
        metrics = pd.read_parquet(
            metrics_path, columns=["t_s", "unfolding", "sim_unfolding", "flags"]
        )
    except (OSError, ValueError) as exc:
        raise DataError(
            f"{path}: unreadable processing output ({exc}); run `kerchief process {path}` again"
        ) from None
    if not isinstance(summary, dict):
        raise DataError(
            f"{summary_path}: not a summary object; run `kerchief process {path}` again"
        )
    manifest = read_manifest(path)
    unusable = metrics["flags"].astype(str).str.contains("|".join(UNUSABLE_FLAGS), regex=True)
    curves = pd.DataFrame(
        {
            "t_s": metrics["t_s"].astype(float),
            "unfolding": metrics["unfolding"].astype(float).where(~unusable),
            "sim_unfolding": metrics["sim_unfolding"].astype(float),
        }
    )
    group = (
        manifest.strategy.name
        if group_by is None
        else group_value(group_by, manifest.model_dump(mode="json"), summary, path)
    )
    report = confined(path, "derived/report/report.html")
    return Session(
        path, group, manifest.strategy.name, summary, curves, report if report.is_file() else None
    )


def session_table(sessions: list[Session], threshold: float) -> pd.DataFrame:
    rows = []
    for s in sessions:
        summ, sim, cmp = s.summary, s.summary.get("sim") or {}, s.summary.get("comparison") or {}
        steady = finite(summ.get("unfolding_steady_mean"))
        rows.append(
            {
                "session": str(s.path),
                "group": s.group,
                "strategy": s.strategy,
                "frames": summ.get("frames"),
                "frames_used": summ.get("frames_used"),
                "frames_flagged": summ.get("frames_flagged"),
                "duration_s": finite(summ.get("duration_s")),
                "unfolding_steady_mean": steady,
                "unfolding_cv": finite(summ.get("unfolding_cv")),
                "t90_s": finite(summ.get("t90_s")),
                # null t90 with a reason: censored (reached too late to hold), not missing
                "t90_reason": summ.get("t90_reason") or "",
                "tracking_rmse_mm": finite(summ.get("tracking_rmse_mm")),
                "tracking_r2": finite(summ.get("tracking_r2")),
                "sim_unfolding_steady_mean": finite(sim.get("unfolding_steady_mean")),
                "sim_t90_s": finite(sim.get("t90_s")),
                "steady_mean_diff": finite(cmp.get("steady_mean_diff")),
                "sim_unfolding_rmse": finite(cmp.get("unfolding_rmse")),
                "success": steady is not None and steady >= threshold,
            }
        )
    table_ = pd.DataFrame(rows)
    for col in table_.columns:
        if col not in ("session", "group", "strategy", "success", "t90_reason"):
            table_[col] = pd.to_numeric(table_[col], errors="coerce").astype(float)
    return table_


def group_table(sessions: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """One row per group, in order of first appearance: n, mean/sd of each figure, success."""
    rows = []
    for name, g in sessions.groupby("group", sort=False):
        row: dict[str, Any] = {"group": name, "n": len(g)}
        for col in GROUPED:
            mean, sd, count = mean_sd(g[col])
            row[f"{col}_mean"], row[f"{col}_sd"], row[f"{col}_n"] = mean, sd, count
        # t90 is averaged over the sessions that reached it; the others are counted
        row["t90_not_reached"] = len(g) - row["t90_s_n"]
        row["successes"] = int(g["success"].sum())
        row["success_rate"] = row["successes"] / len(g)
        row["success_threshold"] = threshold
        rows.append(row)
    out = pd.DataFrame(rows)
    for col in out.columns:
        if col in ("n", "successes", "t90_not_reached") or col.endswith("_n"):
            out[col] = out[col].astype("int64")
        elif col != "group":
            out[col] = pd.to_numeric(out[col]).astype(float)
    return out


def _curves(sessions: list[Session], groups: pd.DataFrame) -> list[GroupCurves]:
    """Each group's measured and simulated curves on one time grid shared by all groups."""
    grid = time_grid([s.curves["t_s"].to_numpy() for s in sessions])
    out = []
    for row in groups.itertuples(index=False):
        members = [s for s in sessions if s.group == row.group]
        measured, simulated = (
            np.array([resample(m.curves["t_s"].to_numpy(), m.curves[col].to_numpy(), grid) for m in members])
            for col in ("unfolding", "sim_unfolding")
        )  # fmt: skip
        out.append(
            GroupCurves(
                row.group, grid, measured, simulated,
                finite(row.unfolding_steady_mean_mean), finite(row.unfolding_steady_mean_sd),
                finite(row.unfolding_cv_mean), finite(row.sim_unfolding_steady_mean_mean),
                f"{int(row.successes)}/{int(row.n)}",
                tuple(tuple(w) for m in members if (w := m.summary.get("steady_window_s"))),
            )
        )  # fmt: skip
    return out


def _group_html(sessions: pd.DataFrame, threshold: float) -> str:
    header = ("group", "n", "steady mean", "CV", "t90", f"success (≥ {threshold:.0%})",
              "tracking RMSE", "simulated steady mean", "measured − simulated")  # fmt: skip
    rows = []
    for name, g in sessions.groupby("group", sort=False):
        ok = int(g["success"].sum())
        rows.append(
            [name, len(g)]
            + [fmt_mean_sd(g[c], **GROUPED[c]) for c in ("unfolding_steady_mean", "unfolding_cv")]
            + [fmt_reached(g["t90_s"], **GROUPED["t90_s"])]
            + [f"{ok}/{len(g)} ({ok / len(g):.0%})"]
            + [fmt_mean_sd(g[c], **GROUPED[c]) for c in ("tracking_rmse_mm", "sim_unfolding_steady_mean", "steady_mean_diff")]
        )  # fmt: skip
    return table(header, rows, [False] + [True] * 8)


def _sessions_html(sessions: list[Session], table_: pd.DataFrame, out_dir: Path) -> str:
    header = ("session", "group", "duration", "steady mean", "CV", "t90", "tracking RMSE",
              "simulated", "measured − simulated", "success")  # fmt: skip
    rows = []
    for s, r in zip(sessions, table_.itertuples(index=False), strict=True):
        name = esc(s.path.name or str(s.path))
        if s.report is not None:
            link = Path(os.path.relpath(s.report.resolve(), out_dir.resolve())).as_posix()
            cell = Raw(f'<a href="{esc(link)}">{name}</a>')
        else:
            cell = Raw(f"{name} <small>(no report)</small>")
        rows.append(
            [cell, s.group, fmt_num(r.duration_s, ".1f", "s"), fmt_pct(r.unfolding_steady_mean),
             fmt_pct(r.unfolding_cv, 2), fmt_t90({"t90_s": r.t90_s, "t90_reason": r.t90_reason}),
             fmt_num(r.tracking_rmse_mm, ".2f", "mm"), fmt_pct(r.sim_unfolding_steady_mean),
             fmt_pp(r.steady_mean_diff), Raw('<span class="ok">✓</span>' if r.success else '<span class="fail">✗</span>')]
        )  # fmt: skip
    return table(header, rows, [False, False] + [True] * 7 + [False])


def _write_table(df: pd.DataFrame, stem: Path, stack: contextlib.ExitStack) -> dict[str, str]:
    """Write the table to temp files renamed into place when ``stack`` closes (with the
    page: a full disk leaves all the old files, never a new page with old tables)."""
    paths = {}
    for ext in ("csv", "parquet"):
        target = stem.with_name(f"{stem.name}.{ext}")
        tmp = stack.enter_context(atomic_path(target))
        df.to_csv(tmp, index=False) if ext == "csv" else df.to_parquet(tmp, index=False)
        paths[ext] = str(target)
    return paths


def write_experiment_report(
    session_dirs: list[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    group_by: str | None = None,
    success_threshold: float = SUCCESS_THRESHOLD,
    stem: str = "experiment",
    sessions_table: bool = True,
    title: str = "Experiment report",
) -> dict[str, Any]:
    """Write ``<stem>.html`` and ``<stem>_groups.{csv,parquet}`` (and, with ``sessions_table``,
    ``<stem>_sessions.{csv,parquet}``) into ``out_dir``; returns the paths and the groups.
    ``title``: the page's heading."""
    if not session_dirs:
        raise ConfigError("no sessions given")
    if not 0.0 < success_threshold <= 2.0:
        raise ConfigError(f"--success-threshold must be within (0, 2], got {success_threshold}")
    names = [str(Path(d).resolve()) for d in session_dirs]
    if len(set(names)) != len(names):
        raise ConfigError("the same session folder is listed twice")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {escaped(str(out))} is a file, not a folder; choose a folder")
    sessions = [load_session(d, group_by) for d in session_dirs]
    out.mkdir(parents=True, exist_ok=True)
    per_session = session_table(sessions, success_threshold)
    groups = group_table(per_session, success_threshold)
    curves = _curves(sessions, groups)
    by = group_by or "strategy"
    ok = int(per_session["success"].sum())
    cards = [
        card("Sessions", str(len(sessions)), f"{len(groups)} group(s) by {by}"),
        card("Success", f"{ok}/{len(sessions)}", f"steady mean ≥ {success_threshold:.0%}"),
        card("Steady mean (all)", fmt_mean_sd(per_session["unfolding_steady_mean"], **GROUPED["unfolding_steady_mean"])),
        card("Tracking RMSE (all)", fmt_mean_sd(per_session["tracking_rmse_mm"], **GROUPED["tracking_rmse_mm"])),
    ]  # fmt: skip
    figures = [
        (plot_comparison(curves, success_threshold), "Strategy comparison: experiment vs model per group (mean ± sd band)"),
        (plot_overlay(curves, success_threshold), "Unfolding curves of every session, group mean ± sd"),
        (plot_steady_bars(curves, success_threshold), "Steady-state unfolding: measured (± sd) and simulated"),
    ]  # fmt: skip
    body = (
        f"<h1>{esc(title)}</h1><p class='sub'>{len(sessions)} sessions, grouped by {esc(by)}; "
        f"unfolding ratio = projected / fully unfolded area; t90 from the first command</p>"
        f'<section class="headline" id="headline">{"".join(cards)}</section>'
        f"<h2>Groups</h2>{_group_html(per_session, success_threshold)}"
        f"<p class='sub'>mean ± sd over sessions (sd with n − 1); a session without a steady "
        f"state counts as no success and has no steady mean, CV or difference.</p>"
        "<h2>Figures</h2>" + "".join(figure_html(png, cap, cap) for png, cap in figures)
        + f"<h2>Sessions</h2>{_sessions_html(sessions, per_session, out)}"
    )  # fmt: skip
    html_path = out / f"{stem}.html"
    with contextlib.ExitStack() as stack:  # every file renamed into place at the end, or none
        stack.enter_context(atomic_path(html_path)).write_text(
            page("kerchief " + title.lower(), body), encoding="utf-8"
        )
        result: dict[str, Any] = {
            "html": str(html_path),
            "groups_table": _write_table(groups, out / f"{stem}_groups", stack),
            "sessions": len(sessions),
            "groups": groups.to_dict(orient="records"),
        }
        if sessions_table:
            result["sessions_table"] = _write_table(per_session, out / f"{stem}_sessions", stack)
    return result


def describe(result: dict[str, Any]) -> str:
    """The command's text: one line per group and where the page and tables are."""
    lines = [f"{result['sessions']} sessions"]
    for g in result["groups"]:
        steady = fmt_pct(g["unfolding_steady_mean_mean"])
        sd = finite(g["unfolding_steady_mean_sd"])
        lines.append(
            f"  {g['group']}: n={g['n']}, steady mean {steady}"
            + (f" ± {100 * sd:.1f}" if sd is not None else "")
            + f", t90 {fmt_reached_stats(g['t90_s_mean'], g['t90_s_sd'], g['t90_s_n'], g['n'])}"
            + f", success {g['successes']}/{g['n']}, tracking RMSE "
            f"{fmt_num(g['tracking_rmse_mm_mean'], '.2f', 'mm')}, simulated "
            f"{fmt_pct(g['sim_unfolding_steady_mean_mean'])}"
        )
    lines.append(f"report: {result['html']}")
    lines.append(f"tables: {result['groups_table']['csv']} and .parquet")
    return "\n".join(lines)


def write_batch_report(processed: list[str], table_stem: str | os.PathLike) -> dict[str, Any]:
    """The experiment page of a batch, beside its table (``<stem>.html``, ``<stem>_groups.*``),
    over the sessions that processed; ``{"error": ...}`` instead of raising, since the batch
    itself is done by then."""
    from kerchief.errors import KerchiefError

    stem = Path(table_stem)
    if not processed:
        return {"error": "no session processed, no report"}
    try:
        return write_experiment_report(processed, stem.parent, stem=stem.name, sessions_table=False)
    except KerchiefError as exc:
        return {"error": str(exc)}
