"""The long twin recovery of `kerchief sim fit` (tests/test_sim_fit.py is the short one).

Records twin sessions whose cloth is not the reference scene, processes them like any
session, fits, and prints what was recovered: values against the truth, bootstrap
intervals, RMSE before/after, the held-out session's error. Cases: (gamma, k_c) with the
measured fingertip path and a measurement gain (the test's setting, more sessions, larger
ensemble); the same from the recorded commands; (gamma, k_s) to show how little the
unfolding says about k_s. First, the calibration time (issue 23): `kerchief sim fit` of three
8 s twin sessions with one parameter (gamma), its wall time and rollouts per second.
Usage: python bench/bench_sim_fit.py [--sessions 5] [--duration-s 3] [--fit-time-only]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import figures
from kerchief.modelling.fit import fit_sessions, parse_param_specs
from kerchief.processing.process import process_session
from kerchief.sim import SimParams
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session

VARIANTS = [{}, {"tk_s": 3.0, "vt_rev_s": 3.0}, {"rt_m": 0.04, "tk_s": 1.5},
            {"vt_rev_s": 3.5}, {"rt_m": 0.045, "tk_s": 2.5}, {"v0_rev_s": 1.5}]  # fmt: skip
CASES = [
    ("gamma+k_c, the defaults (auto drive: measured; nuisance gain)",
     {"gamma_per_s": 2.0, "k_compression_n_m": 20.0}, "gamma_per_s,k_compression_n_m", "auto",
     True),
    ("gamma+k_c, measured drive, gain", {"gamma_per_s": 2.0, "k_compression_n_m": 20.0},
     "gamma_per_s,k_compression_n_m", "measured", True),
    ("gamma+k_c, commanded drive, gain", {"gamma_per_s": 2.0, "k_compression_n_m": 20.0},
     "gamma_per_s,k_compression_n_m", "commanded", True),
    ("gamma+k_s, measured drive, gain", {"gamma_per_s": 2.0, "k_tension_n_m": 500.0},
     "gamma_per_s,k_tension_n_m", "measured", True),
]  # fmt: skip


def record(root: Path, truth: dict, n: int, duration_s: float) -> list[str]:
    cfg = TwinConfig(camera=TwinCamera(width=320, height=240))
    dirs = []
    for k in range(n):
        out = root / f"s{k}"
        record_twin_session(out, "accel", duration_s=duration_s, seed=k, config=cfg,
                            sim_params=SimParams(**truth),
                            strategy_params=VARIANTS[k % len(VARIANTS)])  # fmt: skip
        process_session(out, write_report=False)
        dirs.append(str(out))
    return dirs


def fit_time(root: Path, n: int = 3, duration_s: float = 8.0) -> dict:
    """Wall time and rollouts/s of the `kerchief sim fit` CLI on n twin sessions, 1 parameter."""
    dirs = record(root, {"gamma_per_s": 2.0}, n, duration_s)
    cmd = [sys.executable, "-m", "kerchief.cli", "sim", "fit", *dirs, "--fit-param", "gamma_per_s",
           "--out", str(root / "fit"), "--json"]  # fmt: skip
    t0, load = time.perf_counter(), os.getloadavg()[0]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"kerchief sim fit failed ({out.returncode}): {out.stderr.strip()}")
    wall_s = time.perf_counter() - t0
    fit = json.loads(out.stdout)
    # every evaluation is one ensemble per fitted session; "before" and "after" score all
    rollouts = fit["ensemble"] * (fit["evaluations"] * n + 2 * n)
    return {"sim_fit_s": wall_s, "sim_fit_rollouts": rollouts,
            "sim_fit_rollouts_per_s": rollouts / wall_s,
            "sim_fit_load_avg": max(load, os.getloadavg()[0])}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sessions", type=int, default=5)
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--ensemble", type=int, default=8)
    ap.add_argument("--bootstrap", type=int, default=20)
    ap.add_argument("--fit-time-only", action="store_true", help="only the calibration time")
    args, _ = ap.parse_known_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        timing = fit_time(Path(tmp) / "timing")
        figures.record(**timing)
        print(
            f"sim fit, 3 x 8 s twin sessions, gamma_per_s: {timing['sim_fit_s']:.1f} s wall, "
            f"{timing['sim_fit_rollouts']} rollouts of 8 s, "
            f"{timing['sim_fit_rollouts_per_s']:.1f} rollouts/s; load average "
            f"{timing['sim_fit_load_avg']:.1f}",
            flush=True,
        )
        if args.fit_time_only:
            return
        recorded: dict[str, list[str]] = {}
        for label, truth, params, drive, gain in CASES:
            key = json.dumps(truth, sort_keys=True)
            if key not in recorded:
                recorded[key] = record(Path(tmp) / str(len(recorded)), truth, args.sessions,
                                       args.duration_s)  # fmt: skip
            t0 = time.perf_counter()
            fit, *_ = fit_sessions(recorded[key], parse_param_specs(params), holdout=1,
                                   bootstrap=args.bootstrap, ensemble=args.ensemble,
                                   fit_gain=gain, drive=drive)  # fmt: skip
            row = {"case": label, "wall_s": time.perf_counter() - t0, "truth": truth,
                   "objective_before": fit["objective_before"],
                   "objective_after": fit["objective_after"], "holdout": fit["holdout"],
                   "gain": fit["measurement_gain"]}  # fmt: skip
            for name, p in fit["params"].items():
                row[name] = {"value": p["value"], "interval": p["interval"],
                             "error_pct": 100 * (p["value"] / truth[name] - 1),
                             "inside": p["interval"][0] <= truth[name] <= p["interval"][1]}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
