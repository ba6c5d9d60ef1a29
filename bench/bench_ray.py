"""Ray executor vs the local process pool, measured side by side in one run.

Prints sessions per second for the same twin sessions through ``run_batch`` (local pool,
``--jobs N``) and ``run_batch_ray`` (a local Ray cluster with N CPUs, started before the
timing), and Ray's per-task overhead: the round trip of an empty task.
Usage: python bench/bench_ray.py [SESSIONS] [JOBS]
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from kerchief.batch.run import run_batch
from kerchief.processing.process import process_session
from kerchief.twin.run import record_twin_session

OPTIONS = {"simulate": False, "seed": 0}


def _sessions(root: Path, n: int) -> list[Path]:
    record_twin_session(root / "s0", "accel", duration_s=2.0, seed=0)
    for k in range(1, n):
        shutil.copytree(root / "s0", root / f"s{k}")
    return [root / f"s{k}" for k in range(n)]


def _clear(dirs: list[Path]) -> None:
    for d in dirs:
        shutil.rmtree(d / "derived", ignore_errors=True)


def _empty() -> None:
    return None


def main(n_sessions: int = 8, jobs: int = 2) -> dict:
    try:
        import ray
    except ImportError:
        print("ray is not installed: pip install 'kerchief[ray]'")
        return {}
    from kerchief.batch.ray_tasks import run_batch_ray

    with tempfile.TemporaryDirectory() as tmp:
        dirs = _sessions(Path(tmp), n_sessions)
        t0 = time.perf_counter()
        local = run_batch(dirs, process_session, OPTIONS, jobs=jobs)
        local_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ray.init(num_cpus=jobs, include_dashboard=False, logging_level=logging.WARNING)
        init_s = time.perf_counter() - t0
        try:
            empty = ray.remote(num_cpus=1)(_empty)
            ray.get([empty.remote() for _ in range(jobs)])  # start the workers
            _clear(dirs)
            t0 = time.perf_counter()
            remote = run_batch_ray(dirs, process_session, OPTIONS)
            ray_s = time.perf_counter() - t0
            rounds = 200
            t0 = time.perf_counter()
            for _ in range(rounds):
                ray.get(empty.remote())
            task_ms = (time.perf_counter() - t0) / rounds * 1e3
            t0 = time.perf_counter()
            ray.get([empty.remote() for _ in range(rounds)])
            batched_ms = (time.perf_counter() - t0) / rounds * 1e3
        finally:
            ray.shutdown()
        same = [o.summary for o in local.outcomes] == [o.summary for o in remote.outcomes]
    return {
        "sessions": n_sessions,
        "jobs": jobs,
        "cpus_here": os.cpu_count(),
        "local_pool_sessions_per_s": n_sessions / local_s,
        "ray_sessions_per_s": n_sessions / ray_s,
        "ray_over_local": local_s / ray_s,
        "ray_init_s": init_s,
        "ray_empty_task_round_trip_ms": task_ms,
        "ray_empty_task_pipelined_ms": batched_ms,
        "summaries_identical": same,
    }


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3] if a.isdigit()]
    result = main(*args)
    for key, value in result.items():
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    print(json.dumps(result))
