"""The per-session report: PNG plots and one HTML page, written atomically into ``derived/``.

Plots follow the paper: unfolding measured vs simulated over time (its Fig. 7), fingertip
commanded vs measured x/y with the error (Fig. 8), and a histogram of the tracking error.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
import pandas as pd

from kerchief.capture.atomic import atomic_path, atomic_write_text


def _figure():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, target: Path) -> Path:
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return target


def plot_unfolding(metrics: pd.DataFrame, summary: dict, target: Path) -> Path:
    plt = _figure()
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    t = metrics["t_s"].to_numpy()
    ax.plot(t, metrics["unfolding"], lw=1.2, label="measured (camera)")
    if "sim_unfolding" in metrics and metrics["sim_unfolding"].notna().any():
        ax.plot(t, metrics["sim_unfolding"], lw=1.2, ls="--", label="simulated (same commands)")
    window = summary.get("steady_window_s")
    if window:
        ax.axvspan(window[0], window[1], color="0.9", zorder=0, label="steady window")
    ax.axhline(0.9, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("unfolding ratio")
    ax.set_ylim(0, max(1.1, float(np.nanmax(metrics["unfolding"].to_numpy(), initial=0)) + 0.05))
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Unfolding over time: measured vs simulated")
    _save(fig, target)
    plt.close(fig)
    return target


def plot_tracking(metrics: pd.DataFrame, target: Path) -> Path:
    plt = _figure()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True, layout="constrained")
    t = metrics["t_s"].to_numpy()
    for ax, axis in zip(axes[:2], ("x", "y"), strict=True):
        ax.plot(t, metrics[f"cmd_tip_{axis}_m"] * 1e3, lw=1.0, label="commanded")
        ax.plot(t, metrics[f"meas_tip_{axis}_m"] * 1e3, lw=1.0, ls="--", label="measured")
        ax.set_ylabel(f"fingertip {axis} [mm]")
        ax.legend(loc="upper right", fontsize=8)
    axes[2].plot(t, metrics["tracking_error_mm"], lw=1.0, color="C3")
    axes[2].set_ylabel("error [mm]")
    axes[2].set_xlabel("time [s]")
    axes[0].set_title("Fingertip tracking: commanded vs measured")
    _save(fig, target)
    plt.close(fig)
    return target


def plot_error_histogram(metrics: pd.DataFrame, target: Path) -> Path:
    plt = _figure()
    fig, ax = plt.subplots(figsize=(5, 3.4), layout="constrained")
    err = metrics["tracking_error_mm"].to_numpy()
    err = err[np.isfinite(err)]
    ax.hist(err, bins=40, color="C3", alpha=0.8)
    ax.set_xlabel("fingertip tracking error [mm]")
    ax.set_ylabel("frames")
    ax.set_title("Tracking error")
    _save(fig, target)
    plt.close(fig)
    return target


def _fmt(value) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}"
    return html.escape(str(value))


def write_report(metrics: pd.DataFrame, summary: dict, derived: Path) -> Path:
    """Write ``report.html`` and its PNG plots into ``derived/report/``; returns the HTML path."""
    folder = Path(derived) / "report"
    folder.mkdir(parents=True, exist_ok=True)
    plots = [plot_unfolding(metrics, summary, folder / "unfolding.png")]
    has_tracking = "tracking_error_mm" in metrics and metrics["tracking_error_mm"].notna().any()
    if has_tracking:
        plots.append(plot_tracking(metrics, folder / "tracking.png"))
        plots.append(plot_error_histogram(metrics, folder / "tracking_error_hist.png"))
    rows = []
    for key, value in summary.items():
        if isinstance(value, dict):
            for sub, subval in value.items():
                rows.append(
                    f"<tr><td>{html.escape(key)}.{html.escape(sub)}</td><td>{_fmt(subval)}</td></tr>"
                )
        elif not isinstance(value, list):
            rows.append(f"<tr><td>{html.escape(key)}</td><td>{_fmt(value)}</td></tr>")
    images = "\n".join(f'<p><img src="{p.name}" alt="{p.stem}"></p>' for p in plots)
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>kerchief report</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}
td{{padding:2px 12px;border-bottom:1px solid #ddd}} img{{max-width:100%}}</style></head>
<body><h1>kerchief session report</h1>
<table>{"".join(rows)}</table>
{images}
<details><summary>summary.json</summary><pre>{html.escape(json.dumps(summary, indent=2))}</pre></details>
</body></html>
"""
    return atomic_write_text(folder / "report.html", page)
