"""`make bench`'s one output: out/bench/results.json, written by bench/run_all.py.

Runs run_all.py for real on a filter no bench matches (nothing slow is timed), then checks
the file: every issue-23 key present (None where not measured), the load average a number,
and a partial run merging into what the file held.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("registration_ms", "rs_align_ms", "decode_fps", "segment_measure_ratio", "whole_ratio",
        "rss_ratio", "rollout_10s_ms", "batch_rollout_ms_per_core", "floquet_ms", "live_p95_ms",
        "live_dropped", "sim_fit_s", "load_avg")  # fmt: skip


def _figures():
    sys.path.insert(0, str(ROOT / "bench"))
    try:
        import figures
    finally:
        sys.path.remove(str(ROOT / "bench"))
    return figures


def test_results_json_has_every_key_and_merges(tmp_path):
    figures = _figures()
    assert tuple(figures.KEYS) == KEYS
    out = tmp_path / "bench" / "results.json"
    figures.FIGURES.clear()
    figures.record(registration_ms=3.5, rs_align_ms=7.0)
    figures.skipped("no pyrealsense2", "live_p95_ms")
    data = json.loads(figures.write(out).read_text())
    assert set(KEYS) <= set(data)
    assert data["registration_ms"] == 3.5 and data["decode_fps"] is None
    # every null carries its reason, naming the bench that measures it
    assert "bench_pipeline" in data["decode_fps_skipped"]
    assert all(data[f"{k}_skipped"] for k in KEYS if k != "load_avg" and data[k] is None)
    assert data["live_p95_ms"] is None and data["live_p95_ms_skipped"] == "no pyrealsense2"
    assert isinstance(data["load_avg"], float)
    figures.FIGURES.clear()
    figures.record(decode_fps=120.0)
    merged = json.loads(figures.write(out, merge=True).read_text())
    assert merged["registration_ms"] == 3.5 and merged["decode_fps"] == 120.0
    assert "decode_fps_skipped" not in merged  # measured now: the old reason goes
    figures.FIGURES.clear()


def test_run_all_writes_results_json(tmp_path):
    """The real runner, filtered to no bench: it still writes the file with every key."""
    target = tmp_path / "results.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "KERCHIEF_BENCH_RESULTS": str(target)}
    done = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "run_all.py"), "no-bench-has-this-name"],
        capture_output=True, text=True, env=env, timeout=120, check=True,
    )  # fmt: skip
    assert str(target) in done.stdout
    data = json.loads(target.read_text())
    assert set(KEYS) <= set(data) and isinstance(data["load_avg"], float)
