"""Run every benchmark script in bench/ (files named bench_*.py) and print their output."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
scripts = sorted(here.glob("bench_*.py"))
if not scripts:
    print("no benchmarks yet")
for script in scripts:
    if len(sys.argv) > 1 and not any(word in script.stem for word in sys.argv[1:]):
        continue
    print(f"== {script.stem}")
    runpy.run_path(str(script), run_name="__main__")
