"""Run every benchmark script in bench/ (files named bench_*.py), print their output, and
write their headline figures to out/bench/results.json (bench/figures.py).

Usage: python bench/run_all.py [--full] [WORD ...]  (only scripts whose name contains a WORD;
their figures are merged into the file's). A bench that fails is reported and the others
still run; its keys are null with the reason. By default (`make bench`, about 10 minutes on
an idle two-core machine) bench_sim_fit times only the calibration (its figure,
``sim_fit_s``); ``--full`` also runs its long recovery cases. Env KERCHIEF_BENCH_RESULTS:
another path for the file.
"""

from __future__ import annotations

import os
import runpy
import sys
import time
import traceback
from pathlib import Path

import figures

here = Path(__file__).resolve().parent
RESULTS = Path(os.environ.get("KERCHIEF_BENCH_RESULTS", here.parent / "out/bench/results.json"))
QUICK_ARGS = {"bench_sim_fit": ["--fit-time-only"]}  # what `make bench` passes (no --full)
scripts = sorted(here.glob("bench_*.py"))
if not scripts:
    print("no benchmarks yet")
args = sys.argv[1:]
full = "--full" in args
words = [a for a in args if a != "--full"]  # optional filters: `run_all.py sim live` two
load_before = figures.load_avg()
t_start = time.perf_counter()
for script in scripts:
    if words and not any(word in script.stem for word in words):
        continue
    print(f"== {script.stem}", flush=True)
    # each benchmark parses its own (default) arguments
    sys.argv = [str(script), *([] if full else QUICK_ARGS.get(script.stem, []))]
    t0 = time.perf_counter()
    try:
        runpy.run_path(str(script), run_name="__main__")
    except Exception as exc:  # noqa: BLE001 - one failing bench must not lose the others
        traceback.print_exc()
        why = f"{script.stem} failed: {type(exc).__name__}: {exc}"[:300]
        keys = [k for k, b in figures.SOURCE.items() if b == script.stem]
        figures.skipped(why, *[k for k in keys if figures.FIGURES.get(k) is None])
    wall = time.perf_counter() - t0
    figures.record(**{f"{script.stem}_wall_s": round(wall, 1)})
    print(f"== {script.stem}: {wall:.0f} s", flush=True)
figures.record(load_avg_at_start=load_before, bench_wall_s=round(time.perf_counter() - t_start, 1))
print(f"wrote {figures.write(RESULTS, merge=bool(words))}")
