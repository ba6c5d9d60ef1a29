"""Area accuracy at every D435 colour mode: the twin's truth against the measurement.

For each mode (depth at the matching mode, the same size) one 8 s accel twin session
(seed 3) is recorded and processed without the simulator; printed per mode: the steady
unfolding the pipeline reports and the truth's over the same frames (the same steady
detector), and the per-frame error of the area against the truth's (median of the
relative error and of its magnitude). The table in docs/area-accuracy.md comes from here.
Usage: ``python bench/bench_area_modes.py [WxH ...]`` (default: all five modes);
``python bench/bench_area_modes.py --strategies [SECONDS]``: the median |measured - truth|
unfolding of every session of the three strategies over 5 seeds at 320x240 (folded frames
counted), each session ``SECONDS`` long (default 8).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from kerchief.metrics.series import detect_steady_state
from kerchief.processing.process import (
    STEADY_MIN_DURATION_S,
    STEADY_TOLERANCE,
    STEADY_WINDOW_S,
    process_session,
)
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from kerchief.twin.truth import read_truth

MODES = ((320, 240), (424, 240), (640, 480), (848, 480), (1280, 720))
DURATION_S = 8.0


def measure_mode(root: Path, width: int, height: int, strategy: str = "accel", seed: int = 3,
                 duration_s: float = DURATION_S):  # fmt: skip
    session = root / f"{strategy}-{width}x{height}-{seed}"
    cfg = TwinConfig(camera=TwinCamera(width=width, height=height))
    record_twin_session(session, strategy, duration_s, seed, cfg, overwrite=True)
    summary = process_session(session, simulate=False, write_report=False)
    m = pd.read_parquet(session / "derived" / "metrics.parquet")
    truth = read_truth(session).set_index("index").loc[m["frame_index"]]
    t = m["t_ns"].to_numpy()
    steady = detect_steady_state(
        t, truth["unfolding"].to_numpy(), STEADY_WINDOW_S, STEADY_TOLERANCE, STEADY_MIN_DURATION_S
    )
    rel = m["area_m2_per_pixel"].to_numpy() / truth["area_m2"].to_numpy() - 1.0
    rel = rel[np.isfinite(rel)]
    fold = truth["folded"].to_numpy() == 1
    err_u = np.abs(m["unfolding"].to_numpy() - truth["unfolding"].to_numpy())
    return {
        "folded_frames": int(fold.sum()),
        "median_abs_unfolding_err_folded": float(np.nanmedian(err_u[fold])) if fold.any() else None,
        "mode": f"{width}x{height}",
        "steady_measured": summary["unfolding_steady_mean"],
        "steady_truth": steady.mean if steady.found else float("nan"),
        "median_rel_err_pct": 100 * float(np.median(rel)),
        "median_abs_rel_err_pct": 100 * float(np.median(np.abs(rel))),
        "median_abs_unfolding_err": float(
            np.nanmedian(np.abs(m["unfolding"].to_numpy() - truth["unfolding"].to_numpy()))
        ),
    }


def strategies(duration_s: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for strategy in ("accel", "throw", "inject"):
            for seed in range(5):
                r = measure_mode(Path(tmp), 320, 240, strategy, seed, duration_s)
                f = r["median_abs_unfolding_err_folded"]
                print(
                    f"{strategy:>6} seed {seed}: |unfolding error| median "
                    f"{r['median_abs_unfolding_err']:.4f}; folded frames {r['folded_frames']}"
                    + (f" (their median {f:.4f})" if f is not None else ""),
                    flush=True,
                )


def main() -> None:
    wanted = sys.argv[1:]
    if wanted[:1] == ["--strategies"]:
        strategies(float(wanted[1]) if len(wanted) > 1 else DURATION_S)
        return
    with tempfile.TemporaryDirectory() as tmp:
        for w, h in MODES:
            if wanted and f"{w}x{h}" not in wanted:
                continue
            t0 = time.perf_counter()
            r = measure_mode(Path(tmp), w, h)
            sm = r["steady_measured"]
            print(
                f"{r['mode']:>9}: steady {sm if sm is None else round(sm, 4)} vs truth "
                f"{r['steady_truth']:.4f}; area error median {r['median_rel_err_pct']:+.2f} %, "
                f"|.| {r['median_abs_rel_err_pct']:.2f} %; |unfolding error| median "
                f"{r['median_abs_unfolding_err']:.4f} ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
