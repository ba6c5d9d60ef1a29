"""Figures of the experiment report: unfolding curves per group (mean ± sd band), the paper's
strategy comparison (experiment beside model, one panel per strategy, its Fig. 7) and the
steady means side by side. Each returns PNG bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kerchief.reports.html import png_bytes, pyplot

GRID_STEP_S = 0.05


@dataclass
class GroupCurves:
    """One group's unfolding curves on a common time grid (NaN outside a session's range)."""

    name: str
    t_s: np.ndarray
    measured: np.ndarray  # (sessions, grid)
    simulated: np.ndarray  # (sessions, grid)
    steady_mean: float | None = None
    steady_sd: float | None = None
    cv_mean: float | None = None
    sim_steady_mean: float | None = None
    success: str = ""
    steady_windows_s: tuple[tuple[float, float], ...] = ()  # per session that has one

    @property
    def n(self) -> int:
        return int(self.measured.shape[0])


def resample(t_s: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``values`` at ``grid`` by linear interpolation over the finite samples; NaN outside them."""
    ok = np.isfinite(t_s) & np.isfinite(values)
    out = np.full(grid.shape, np.nan)
    if ok.sum() < 2:
        return out
    t, v = t_s[ok], values[ok]
    inside = (grid >= t[0]) & (grid <= t[-1])
    out[inside] = np.interp(grid[inside], t, v)
    return out


def time_grid(times_s: Sequence[np.ndarray]) -> np.ndarray:
    """A common grid from 0 to the latest of the sessions' times, every GRID_STEP_S."""
    end = max((float(np.nanmax(t)) for t in times_s if len(t)), default=0.0)
    return np.arange(0.0, end + GRID_STEP_S / 2, GRID_STEP_S)


def _band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sd over sessions per grid point (sd 0 where one session covers it)."""
    count = np.sum(np.isfinite(values), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.nansum(values, axis=0)
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        sq = np.nansum((values - mean) ** 2, axis=0)
        sd = np.where(count > 1, np.sqrt(sq / np.maximum(count - 1, 1)), 0.0)
    return mean, np.where(count > 0, sd, np.nan)


def plot_overlay(groups: Sequence[GroupCurves], threshold: float) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 4), layout="constrained")
    for i, g in enumerate(groups):
        color = f"C{i % 10}"
        for row in g.measured:
            ax.plot(g.t_s, row, color=color, lw=0.6, alpha=0.35)
        mean, sd = _band(g.measured)
        ax.fill_between(g.t_s, mean - sd, mean + sd, color=color, alpha=0.2, lw=0)
        ax.plot(g.t_s, mean, color=color, lw=2, label=f"{g.name} (n={g.n}): mean ± sd")
    ax.axhline(threshold, color="0.5", lw=0.8, ls=":", label=f"{threshold:.0%} unfolded")
    ax.set_xlabel("time since first frame [s]")
    ax.set_ylabel("unfolding ratio [–]")
    ax.set_ylim(0, 1.1)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Measured unfolding per group (thin: sessions; band: mean ± sd)")
    data = png_bytes(fig)
    plt.close(fig)
    return data


def plot_comparison(groups: Sequence[GroupCurves], threshold: float) -> bytes:
    """The paper's experiment-vs-model comparison: one panel per strategy."""
    plt = pyplot()
    n = max(len(groups), 1)
    fig, axes = plt.subplots(
        1,
        n,
        figsize=(min(3.4 * n + 0.8, 12), 3.4),
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for ax, (i, g) in zip(axes[0], enumerate(groups), strict=False):
        color = f"C{i % 10}"
        mean, sd = _band(g.measured)
        ax.fill_between(g.t_s, mean - sd, mean + sd, color=color, alpha=0.25, lw=0)
        ax.plot(g.t_s, mean, color=color, lw=1.6, label="experiment (mean ± sd)")
        if np.isfinite(g.simulated).any():
            sim, _ = _band(g.simulated)
            ax.plot(g.t_s, sim, color="k", lw=1.2, ls="--", label="model (same commands)")
        for k, (start, end) in enumerate(g.steady_windows_s):
            ax.hlines(1.04 - 0.015 * k, start, end, color=color, lw=2.5,
                      label="steady windows" if k == 0 else None)  # fmt: skip
        ax.axhline(threshold, color="0.5", lw=0.8, ls=":")
        steady = "—" if g.steady_mean is None else f"{g.steady_mean:.1%}"
        ax.set_title(f"{g.name} (n={g.n})\nsteady {steady}, success {g.success}", fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylim(0, 1.1)
    axes[0][0].set_ylabel("unfolding ratio [–]")
    for ax in axes[0]:
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle("Strategy comparison: experiment vs model", fontsize=10)
    data = png_bytes(fig)
    plt.close(fig)
    return data


def plot_steady_bars(groups: Sequence[GroupCurves], threshold: float) -> bytes:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.5, 1.6 * len(groups) + 2), 3.4), layout="constrained")
    x = np.arange(len(groups))
    measured = [np.nan if g.steady_mean is None else g.steady_mean for g in groups]
    spread = [0.0 if g.steady_sd is None else g.steady_sd for g in groups]
    simulated = [np.nan if g.sim_steady_mean is None else g.sim_steady_mean for g in groups]
    ax.bar(x - 0.18, measured, 0.36, yerr=spread, capsize=3, color="C0", label="measured ± sd")
    ax.bar(x + 0.18, simulated, 0.36, color="0.6", label="simulated")
    for xi, m in zip(x, measured, strict=True):
        if not np.isfinite(m):
            ax.text(xi - 0.18, 0.03, "no steady\nstate", ha="center", fontsize=7, rotation=90)
    ax.axhline(threshold, color="0.3", lw=0.8, ls=":", label=f"success threshold {threshold:.0%}")
    ax.set_xticks(x, [f"{g.name}\n(n={g.n})" for g in groups])
    ax.set_ylabel("steady unfolding ratio [–]")
    ax.set_ylim(0, 1.15)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title("Steady-state unfolding per group")
    data = png_bytes(fig)
    plt.close(fig)
    return data
