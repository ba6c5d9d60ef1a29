"""The per-session report: one self-contained HTML page in ``derived/report/``.

Headline figures first (unfolding steady mean, CV, t90, tracking RMSE/R², simulator
agreement, frames), then the plots, which follow the paper: unfolding measured vs simulated
over time (its Fig. 7), fingertip commanded vs measured x/y with the error (Fig. 8), and a
histogram of the tracking error; the full summary folded below. Plots are embedded as
base64 PNG (the page opens offline, anywhere) and also written beside it as PNG files.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.fileio.atomic import atomic_write_bytes, atomic_write_text
from kerchief.reports.html import (
    card,
    esc,
    figure_html,
    finite,
    fmt_duration_ns,
    fmt_num,
    fmt_pct,
    fmt_pp,
    fmt_t90,
    fmt_time_ns,
    page,
    png_bytes,
    pyplot,
    table,
)

SUCCESS_THRESHOLD = 0.9  # the paper's "unfolded": projected area ≥ 90 % of the unfolded area


def plot_unfolding(metrics: pd.DataFrame, summary: dict) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    t = metrics["t_s"].to_numpy()
    ax.plot(t, metrics["unfolding"], lw=1.2, label="measured (camera)")
    if "sim_unfolding" in metrics and metrics["sim_unfolding"].notna().any():
        ax.plot(t, metrics["sim_unfolding"], lw=1.2, ls="--", label="simulated (same commands)")
    window = summary.get("steady_window_s")
    if window:
        ax.axvspan(window[0], window[1], color="0.88", zorder=0, label="steady window")
    mean = finite(summary.get("unfolding_steady_mean"))
    if mean is not None and window:
        ax.hlines(mean, window[0], window[1], color="C0", lw=0.8, ls="-.", label="steady mean")
    ax.axhline(SUCCESS_THRESHOLD, color="0.5", lw=0.8, ls=":", label="90 % unfolded")
    note = f"t90 {fmt_t90(summary)}"
    if summary.get("t90_reason"):
        note += f": {summary['t90_reason']}"
    ax.text(0.01, 0.03, note, transform=ax.transAxes, fontsize=8, color="0.25")
    ax.set_xlabel("time since first frame [s]")
    ax.set_ylabel("unfolding ratio [–]")
    top = float(np.nanmax(metrics["unfolding"].to_numpy(), initial=0))
    ax.set_ylim(0, max(1.1, top + 0.05))
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Unfolding over time: measured vs simulated")
    data = png_bytes(fig)
    plt.close(fig)
    return data


def plot_tracking(metrics: pd.DataFrame) -> bytes:
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True, layout="constrained")
    t = metrics["t_s"].to_numpy()
    for ax, axis in zip(axes[:2], ("x", "y"), strict=True):
        ax.plot(t, metrics[f"cmd_tip_{axis}_m"] * 1e3, lw=1.0, label="commanded")
        ax.plot(t, metrics[f"meas_tip_{axis}_m"] * 1e3, lw=1.0, ls="--", label="measured")
        ax.set_ylabel(f"fingertip {axis} [mm]")
        ax.legend(loc="upper right", fontsize=8)
    axes[2].plot(t, metrics["tracking_error_mm"], lw=1.0, color="C3", label="|error|")
    axes[2].set_ylabel("error [mm]")
    axes[2].set_xlabel("time since first frame [s]")
    axes[2].legend(loc="upper right", fontsize=8)
    axes[0].set_title("Fingertip tracking at frame times: commanded vs measured")
    data = png_bytes(fig)
    plt.close(fig)
    return data


def plot_error_histogram(metrics: pd.DataFrame) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4), layout="constrained")
    err = metrics["tracking_error_mm"].to_numpy()
    err = err[np.isfinite(err)]
    ax.hist(err, bins=40, color="C3", alpha=0.8, label=f"{len(err)} frames")
    ax.set_xlabel("fingertip tracking error [mm]")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8)
    ax.set_title("Tracking error at frame times")
    data = png_bytes(fig)
    plt.close(fig)
    return data


def _t90_note(summary: dict) -> str:
    if summary.get("t90_reason"):
        return str(summary["t90_reason"])
    hold = finite(summary.get("t90_min_hold_s"))
    held = f", held ≥ {hold:g} s" if hold else ""
    return f"first command → stays ≥ 90 %{held}"


def headline_cards(summary: dict) -> str:
    sim, cmp = summary.get("sim") or {}, summary.get("comparison") or {}
    window = summary.get("steady_window_s")
    steady = finite(summary.get("unfolding_steady_mean"))
    css = "" if steady is None else "ok" if steady >= SUCCESS_THRESHOLD else "fail"
    steady_note = f"steady {window[0]:.1f}–{window[1]:.1f} s" if window else "no steady state found"
    r2 = fmt_num(summary.get("tracking_r2"), ".4f")
    samples = summary.get("tracking_samples")
    tracking_note = f"R² {r2}" + (f" · {samples} encoder samples" if samples else "")
    controller = summary.get("controller") or {}
    if controller.get("cycles"):  # why tracking is poor: the limits clipped the commands
        clipped = (controller.get("clamps") or {}).get("commands_clipped", 0)
        tracking_note += f" · {100 * clipped / controller['cycles']:.1f} % of commands clipped"
    agreement = (
        f"RMSE {fmt_num(cmp.get('unfolding_rmse'), '.3f')} · "
        f"r {fmt_num(cmp.get('correlation'), '.3f')} · "
        f"t90 {fmt_t90(sim)}"
    )
    timing = summary.get("frame_timing") or {}
    frames_note = (
        f"{summary.get('frames_flagged', 0)} flagged · {timing.get('dropped_frames', 0)} dropped"
        f" · {fmt_num(summary.get('duration_s'), '.1f', 's')}"
    )
    cards = [
        card("Unfolding, steady mean", fmt_pct(steady), steady_note, css),
        card("CV (steady window)", fmt_pct(summary.get("unfolding_cv"), 2), "sd / mean"),
        card("t90", fmt_t90(summary), _t90_note(summary)),
        card("Tracking RMSE", fmt_num(summary.get("tracking_rmse_mm"), ".2f", "mm"), tracking_note),
        card("Simulator steady mean", fmt_pct(sim.get("unfolding_steady_mean")), agreement),
        card("Measured − simulated", fmt_pp(cmp.get("steady_mean_diff")), "steady means"),
        card(
            "Frames used",
            f"{summary.get('frames_used', '—')} / {summary.get('frames', '—')}",
            frames_note,
        ),
    ]
    truth = summary.get("truth") or {}
    if "folded_frames" in truth:  # a twin session: the truth says when the cloth folded
        folded, window = truth["folded_frames"], truth.get("folded_window_s")
        note = (f"{window[0]:.1f}–{window[1]:.1f} s · " if window else "") + (
            f"|measured − truth| median {fmt_num(truth.get('median_abs_unfolding_error'), '.4f')}"
        )
        cards.append(card("Folded frames (twin truth)",
                          f"{folded} / {truth.get('frames', '—')}", note))  # fmt: skip
    return f'<section class="headline" id="headline">{"".join(cards)}</section>'


def headline_text(summary: dict) -> str:
    """The headline figures on one line (what ``make demo`` ends with)."""
    sim, cmp = summary.get("sim") or {}, summary.get("comparison") or {}
    return (
        f"unfolding {fmt_pct(summary.get('unfolding_steady_mean'))} steady "
        f"(CV {fmt_pct(summary.get('unfolding_cv'), 2)}), "
        f"t90 {fmt_t90(summary)}, "
        f"tracking RMSE {fmt_num(summary.get('tracking_rmse_mm'), '.2f', 'mm')} "
        f"(R² {fmt_num(summary.get('tracking_r2'), '.4f')}), "
        f"simulator {fmt_pct(sim.get('unfolding_steady_mean'))} "
        f"({fmt_pp(cmp.get('steady_mean_diff'))}), "
        f"frames {summary.get('frames_used', '—')}/{summary.get('frames', '—')} used, "
        f"{summary.get('frames_flagged', 0)} flagged"
    )


def _kv(rows: list[tuple[str, Any]]) -> str:
    return table(("field", "value"), [(k, v) for k, v in rows])


def _clock_section(clock: dict | None) -> str:
    if not clock:
        return "<p>No clock fit (no camera timestamps).</p>"
    rows = [
        ("method", clock.get("method", "—")),
        ("reference: camera clock", fmt_duration_ns(clock.get("ref_device_ns"))),
        ("reference: host clock", fmt_time_ns(clock.get("ref_host_ns"))),
        ("offset (host time at camera clock zero)", fmt_time_ns(clock.get("offset_ns"))),
        ("drift", fmt_num(clock.get("drift_ppm"), ".3f", "ppm")),
        ("residual rms / max", f"{fmt_num(clock.get('residual_ms'), '.3f', 'ms')} / "
         f"{fmt_num(clock.get('residual_max_ms'), '.3f', 'ms')}"),
        ("frames fitted / outliers", f"{clock.get('n_frames', '—')} / {clock.get('n_outliers', '—')}"),
    ]  # fmt: skip
    return _kv(rows)


def _timing_section(timing: dict | None) -> str:
    if not timing:
        return "<p>No frame timing.</p>"
    period = finite(timing.get("period_ns"))
    fps = f" ({1e9 / period:.2f} frames/s)" if period else ""
    out = _kv(
        [
            ("frame period", fmt_duration_ns(period) + fps),
            ("dropped frames", timing.get("dropped_frames", "—")),
            ("duplicated frames", timing.get("duplicated_frames", "—")),
        ]
    )
    gaps = timing.get("gaps") or []
    if gaps:
        out += "<p>Gaps (frames missing after a frame):</p>"
        out += table(("after frame", "missing"), gaps, (True, True))
    return out


def _sim_section(sim: dict, cmp: dict) -> str:
    rows = [
        ("prediction", sim.get("prediction", "— (simulator off)")),
        ("steady mean", fmt_pct(sim.get("unfolding_steady_mean"))),
        ("t90", fmt_t90(sim) + (f" ({sim['t90_reason']})" if sim.get("t90_reason") else "")),
        ("members unfolded (final ≥ 90 %)", fmt_pct(sim.get("ensemble_unfolded_fraction"), 0)),
        ("RMSE measured vs simulated", fmt_num(cmp.get("unfolding_rmse"), ".4f")),
        ("steady mean, measured − simulated", fmt_pp(cmp.get("steady_mean_diff"))),
        ("t90, measured − simulated", fmt_num(cmp.get("t90_diff_s"), "+.2f", "s")),
        ("correlation over frames", fmt_num(cmp.get("correlation"), ".4f")),
    ]
    out = _kv(rows)
    seeds, finals = sim.get("ensemble_seeds") or [], sim.get("ensemble_final_unfolding") or []
    if finals:
        members = [
            (s, fmt_pct(f), "yes" if (finite(f) or 0) >= SUCCESS_THRESHOLD else "no")
            for s, f in zip(seeds, finals, strict=False)
        ]
        out += "<p>Ensemble members:</p>" + table(
            ("seed", "final unfolding", "unfolded"), members, (True, True, False)
        )
    return out


def _truth_section(truth: dict | None) -> str:
    """The twin's truth beside the measurement (processing.twin_truth)."""
    if "problem" in truth:
        return f"<p>{esc(truth['problem'])}</p>"
    window = truth.get("folded_window_s")
    rows = [
        ("frames compared", truth.get("frames")),
        ("folded frames (the cloth covers > 1 % of its area twice)",
         f"{truth.get('folded_frames')} ({fmt_pct(truth.get('folded_fraction'), 1)})"),
        ("first / last folded frame", f"{window[0]:.2f} / {window[1]:.2f} s" if window else "—"),
        ("truth steady mean (same detector)", fmt_pct(truth.get("unfolding_steady_mean"))),
        ("|measured − truth| median", fmt_num(truth.get("median_abs_unfolding_error"), ".4f")),
        ("… on folded frames", fmt_num(truth.get("median_abs_unfolding_error_folded"), ".4f")),
        ("measured fold signal", truth.get("measured_fold_signal", "—")),
    ]  # fmt: skip
    return _kv(rows)


def _value(v: Any) -> Any:
    if isinstance(v, list):
        return ", ".join(str(x) for x in v) if v else "—"
    if isinstance(v, float):
        return fmt_num(v, ".4g")
    return "—" if v is None else v


def _problems(problems: list) -> str:
    if not problems:
        return ""
    items = "".join(f"<li>{esc(p)}</li>" for p in problems)
    return f'<div class="problems"><b>{len(problems)} problem(s)</b><ul>{items}</ul></div>'


SECTIONS = ("clock", "frame_timing", "sim", "comparison", "options", "problems", "controller",
            "truth")  # fmt: skip


def _controller_section(controller: dict | None) -> str:
    """The wrist controller's limit clamps and saturated corrections (the twin's record)."""
    if not controller:
        return "<p>not recorded (the twin records its controller's counts)</p>"
    cycles = controller.get("cycles") or 0
    rows = [("control cycles", cycles)]
    for group, label in (
        ("clamps", "commands clipped by"),
        ("saturated_cycles", "cycles at bound"),
    ):
        for name, count in (controller.get(group) or {}).items():
            share = f" ({100 * count / cycles:.1f} %)" if cycles else ""
            # the clamps' total beside the count per limit (a command can hit several)
            field = "commands clipped by any limit" if name == "commands_clipped" else None
            rows.append((field or f"{label} {name}", f"{count}{share}"))
    return _kv(rows)


def details_html(summary: dict) -> str:
    sim, cmp = summary.get("sim") or {}, summary.get("comparison") or {}
    options = summary.get("options") or {}
    rest = [
        (k, _value(v)) for k, v in summary.items() if k not in SECTIONS and not isinstance(v, dict)
    ]
    parts = [
        ("Simulator and comparison", _sim_section(sim, cmp)),
        ("Clock fit (camera → host)", _clock_section(summary.get("clock"))),
        ("Frame timing", _timing_section(summary.get("frame_timing"))),
        (
            "Wrist controller: limit clamps and saturation",
            _controller_section(summary.get("controller")),
        ),
        ("Processing options", _kv([(k, _value(v)) for k, v in options.items()])),
        ("All summary values", _kv(rest)),
        ("summary.json", f"<pre>{esc(json.dumps(summary, indent=2))}</pre>"),
    ]
    if summary.get("truth"):  # a twin session
        parts.insert(1, ("Twin truth: folds and the measurement's error",
                         _truth_section(summary["truth"])))  # fmt: skip
    return "".join(f"<details><summary>{esc(t)}</summary>{b}</details>" for t, b in parts)


def _title(derived: Path) -> str:
    """The session (its folder's last two names), strategy and source, for the page's top."""
    from kerchief.capture.manifest import read_manifest
    from kerchief.errors import KerchiefError

    session = Path(derived).resolve().parent
    name = "/".join(session.parts[-2:])
    try:
        m = read_manifest(session)
    except (KerchiefError, OSError):
        return name
    return f"{name} · strategy {m.strategy.name} · source: {m.source}"


def write_report(metrics: pd.DataFrame, summary: dict, derived: Path) -> Path:
    """Write ``report.html`` (and its plots as PNG) into ``derived/report/``; returns the path."""
    folder = Path(derived) / "report"
    folder.mkdir(parents=True, exist_ok=True)
    plots = [("unfolding", plot_unfolding(metrics, summary), "Unfolding ratio over time")]
    if "tracking_error_mm" in metrics and metrics["tracking_error_mm"].notna().any():
        plots.append(("tracking", plot_tracking(metrics), "Fingertip tracking (x, y, error)"))
        plots.append(("tracking_error_hist", plot_error_histogram(metrics), "Error histogram"))
    for name, png, _ in plots:
        atomic_write_bytes(folder / f"{name}.png", png)
    title = _title(Path(derived))
    body = (
        f"<h1>Session report</h1><p class='sub'>{esc(title)}</p>"
        + headline_cards(summary)
        + _problems(summary.get("problems") or [])
        + "<h2>Figures</h2>"
        + "".join(figure_html(png, alt, alt) for _, png, alt in plots)
        + "<h2>Details</h2>"
        + details_html(summary)
    )
    return atomic_write_text(
        folder / "report.html", page(f"kerchief session {title.split(' · ')[0]}", body)
    )
