"""Run every benchmark script in bench/ (files named bench_*.py), print their output, and
write their headline figures to out/bench/results.json (bench/figures.py).

Usage: python bench/run_all.py [WORD ...]  (only scripts whose name contains a WORD; their
figures are merged into the file's). Env KERCHIEF_BENCH_RESULTS: another path for the file.
"""

from __future__ import annotations

import os
import runpy
import sys
from pathlib import Path

import figures

here = Path(__file__).resolve().parent
RESULTS = Path(os.environ.get("KERCHIEF_BENCH_RESULTS", here.parent / "out/bench/results.json"))
scripts = sorted(here.glob("bench_*.py"))
if not scripts:
    print("no benchmarks yet")
words = sys.argv[1:]  # optional filters: `make bench` runs all, `run_all.py sim live` two
load_before = figures.load_avg()
for script in scripts:
    if words and not any(word in script.stem for word in words):
        continue
    print(f"== {script.stem}", flush=True)
    sys.argv = [str(script)]  # each benchmark parses its own (default) arguments
    runpy.run_path(str(script), run_name="__main__")
figures.record(load_avg_at_start=load_before)
print(f"wrote {figures.write(RESULTS, merge=bool(words))}")
