"""What ``kerchief sim fit`` writes and what reads it back: DIR/fit.json, DIR/report.html
(measured vs simulated before and after the fit, per session, figures embedded), and
:func:`fitted_params` for ``process --sim-params``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from kerchief.fileio.atomic import atomic_path
from kerchief.modelling.fit import Problem
from kerchief.reports.html import (
    card,
    esc,
    figure_html,
    fmt_num,
    page,
    png_bytes,
    pyplot,
    table,
)
from kerchief.sim import SimParams
from kerchief.stage.sim_model import sim_model


def write_fit(
    out_dir: str | Path,
    result: dict,
    problem: Problem,
    before: list[np.ndarray],
    after: list[np.ndarray],
) -> dict[str, str]:
    """DIR/fit.json and DIR/report.html; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fit_path, report = out / "fit.json", out / "report.html"
    page = _report(result, problem, before, after)
    # both renamed into place together: a full disk keeps the old pair, never a new fit.json
    # beside an old report
    with atomic_path(fit_path) as fit_tmp, atomic_path(report) as report_tmp:
        fit_tmp.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        report_tmp.write_text(page, encoding="utf-8")
    return {"fit": str(fit_path), "report": str(report)}


def _report(result: dict, problem: Problem, before, after) -> str:
    plt = pyplot()
    parts = [
        '<div class="headline">',
        card("RMSE before", fmt_num(result["objective_before"]), "reference scene"),
        card("RMSE after", fmt_num(result["objective_after"]), "fitted model"),
    ]
    if result.get("holdout"):
        h = result["holdout"]
        parts.append(
            card("held-out RMSE", fmt_num(h["rmse_after"]), f"before {fmt_num(h['rmse_before'])}")
        )
    parts.append("</div><h2>Parameters</h2>")
    ident = result.get("identifiability", {})
    rows = [
        (name, fmt_num(p["value"], ".4g"), f"{fmt_num(p['interval'][0], '.4g')} – "
         f"{fmt_num(p['interval'][1], '.4g')}", _resamples(p),
         _identified(ident.get(name)), f"{p['range'][0]:g} – {p['range'][1]:g}")
        for name, p in result["params"].items()
    ]  # fmt: skip
    g = result.get("measurement_gain")
    if g:
        rows.append(("measurement gain (nuisance)", fmt_num(g["value"], ".4g"),
                     f"{fmt_num(g['interval'][0], '.4g')} – {fmt_num(g['interval'][1], '.4g')}",
                     _resamples(g), "", ""))  # fmt: skip
    head = ["field", "value", "interval (joint bootstrap 95 %)", "resamples", "identified",
            "searched"]  # fmt: skip
    parts.append(table(head, rows))
    parts.append(
        f"<p class='sub'>drive replayed: {esc(result.get('drive', ''))}; a parameter not "
        "identified (interval at a bound, flat profile or strongly correlated) gets its whole "
        f"searched range; {esc(result['objective'])}; {esc(result['optimizer'])}; kerchief "
        f"{esc(result.get('kerchief_version', ''))}.</p>"
    )
    parts.append("<h2>Sessions</h2>")
    srows = [
        (s["session"], s["role"], s["frames"], fmt_num(s["rmse_before"]), fmt_num(s["rmse_after"]))
        for s in result["sessions"]
    ]
    parts.append(table(["session", "role", "frames", "RMSE before", "RMSE after"], srows))
    for k, s in enumerate(problem.sessions):
        fig, ax = plt.subplots(figsize=(8, 2.8), layout="constrained")
        t = (s.frame_t_ns - s.frame_t_ns[0]) * 1e-9
        ax.plot(t, s.measured, ".", ms=3, color="k", label="measured")
        ax.plot(t, before[k], color="tab:gray", lw=1.2, label="reference scene")
        ax.plot(t, after[k], color="tab:red", lw=1.5, label="fitted")
        ax.set_xlabel("time from the first usable frame (s)")
        ax.set_ylabel("unfolding")
        ax.legend(loc="lower right", fontsize=8)
        role = result["sessions"][k]["role"]
        parts.append(
            figure_html(
                png_bytes(fig),
                f"unfolding of {s.name}",
                f"{s.name} ({role}): measured unfolding and the nearest ensemble member of the sim "
                "replayed on the session's recorded commands, before and after the fit",
            )
        )
        plt.close(fig)
    return page("kerchief sim fit", "".join(parts))


def _resamples(entry: dict) -> str:
    n, distinct = entry.get("resamples", 0), entry.get("distinct_resamples", 0)
    return f"{n} ({distinct} distinct)" if n else "none"


def _identified(check: dict | None) -> str:
    if check is None:
        return ""
    return "yes" if check["identified"] else "no: " + ", ".join(check["reasons"])


def fitted_params(fit: Any, base: SimParams) -> SimParams:
    """``base`` with a fit's fixed fields and fitted values (see :func:`sim_model`)."""
    return base.with_(**sim_model(fit)["params"])
