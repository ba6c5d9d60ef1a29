"""Simulator speed, measured side by side in one run (targets: rollout_10s_ms <= 5,
speedup >= 200, batch_rollout_ms_per_core <= 1 (one core's time per full noisy 10 s rollout
in a batch of 256), floquet_ms <= 30; docs/sim.md has the measured figures)."""

from __future__ import annotations

import json
import os

import figures
from kerchief.modelling.runs import bench

if __name__ == "__main__":
    load = os.getloadavg()[0]
    result = bench()
    figures.record(**{k: v for k, v in result.items() if k != "notes"},
                   sim_load_avg=max(load, os.getloadavg()[0]))  # fmt: skip
    for key, value in result.items():
        if key != "notes":
            print(f"{key}: {value:.4g}")
    print(json.dumps(result))
