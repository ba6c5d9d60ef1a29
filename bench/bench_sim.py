"""Simulator speed, measured side by side in one run (targets: rollout_10s_ms <= 10,
speedup >= 200, batch256 per-rollout cost <= the single rollout's, floquet_ms <= 100)."""

from __future__ import annotations

import json

from kerchief.pipeline.sim_runs import bench

if __name__ == "__main__":
    result = bench()
    for key, value in result.items():
        if key != "notes":
            print(f"{key}: {value:.4g}")
    print(json.dumps(result))
