"""Crash harness: `record`, `process`, `batch` and `export` killed with SIGKILL at random
points; a rerun must end complete and equal to an uninterrupted run.

Kill times are drawn (seeded) over the measured length of an uninterrupted run, so they
fall anywhere from start-up to the final renames. After each kill the outputs must be
either the old complete ones or recognisably incomplete (no ``summary.json``, no dataset
folder), never a cut output vouched for by a completion marker.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import psutil
import pyarrow.parquet as pq
import pytest

from kerchief.capture.can_log_read import CanReadResult, read_blf
from kerchief.capture.session_reader import SessionReader
from kerchief.datasets.demo_session import write_demo_session
from kerchief.sinks.mask_store import iter_masks, read_mask_manifest
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session

RNG = np.random.default_rng(15)
KERCHIEF = [sys.executable, "-m", "kerchief.cli"]


def _run(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*KERCHIEF, *argv], capture_output=True, text=True, timeout=timeout)


def _killed_after(delay_s: float, *argv: str) -> int:
    """Start ``kerchief argv``, SIGKILL it (and its workers) after ``delay_s``; its exit code."""
    proc = subprocess.Popen(
        [*KERCHIEF, *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        proc.wait(timeout=delay_s)
    except subprocess.TimeoutExpired:
        family = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
        for child in family:  # a killed parent's pool workers would finish on their own
            with contextlib.suppress(psutil.Error):
                child.kill()
    return proc.wait(timeout=60)


def _timed(*argv: str) -> float:
    t0 = time.monotonic()
    done = _run(*argv)
    assert done.returncode == 0, done.stderr
    return time.monotonic() - t0


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    root = tmp_path_factory.mktemp("crash")
    session = root / "twin"
    cfg = TwinConfig(camera=TwinCamera(width=160, height=120))
    record_twin_session(session, "accel", duration_s=2.0, seed=7, config=cfg)
    return session


def _outputs(session: Path) -> tuple[pd.DataFrame, list, dict]:
    derived = session / "derived"
    metrics = pd.read_parquet(derived / "metrics.parquet")
    masks = [(i, t, m.tobytes()) for i, t, m in iter_masks(derived / "masks")]
    summary = json.loads((derived / "summary.json").read_text())
    return metrics, masks, summary


def _consistent_or_incomplete(session: Path) -> str:
    """After a kill: a summary.json vouches only for complete outputs that agree with it."""
    derived = session / "derived"
    if not (derived / "summary.json").exists():
        return "incomplete"
    metrics, masks, summary = _outputs(session)
    doc = read_mask_manifest(derived / "masks")
    assert doc["complete"] and doc["frames"] == len(metrics) == len(masks)
    assert summary["frames"] >= len(metrics) > 0
    return "complete"


def test_process_killed_anywhere_then_resumed_equals_an_uninterrupted_run(twin, tmp_path):
    ref = tmp_path / "ref"
    shutil.copytree(twin, ref)
    length_s = _timed("process", str(ref), "--no-report", "--quiet")
    expected_metrics, expected_masks, _ = _outputs(ref)
    states = []
    for k, frac in enumerate(RNG.uniform(0.3, 1.1, size=4)):
        s = tmp_path / f"s{k}"
        shutil.copytree(ref if k % 2 else twin, s)  # a re-process, and a first process
        _killed_after(frac * length_s, "process", str(s), "--no-report", "--quiet")
        states.append(_consistent_or_incomplete(s))
        done = _run("batch", str(s), "--resume", "--quiet", "--json",
                    "--table", str(tmp_path / f"table{k}"))  # fmt: skip
        assert done.returncode == 0, done.stderr
        metrics, masks, _ = _outputs(s)
        pd.testing.assert_frame_equal(metrics, expected_metrics)
        assert masks == expected_masks
        leftovers = [p.name for p in (s / "derived").rglob(".*") if "lock" not in p.name]
        assert leftovers == [], leftovers
    print("process kill states:", states)


def test_batch_survives_a_killed_worker(twin, tmp_path):
    sessions = [tmp_path / "a", tmp_path / "b"]
    for s in sessions:
        shutil.copytree(twin, s)
    proc = subprocess.Popen(
        [*KERCHIEF, "batch", *map(str, sessions), "--jobs", "2", "--json", "--quiet",
         "--table", str(tmp_path / "table")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        victim = None
        deadline = time.monotonic() + 120
        # a worker, once a session is under way (its masks' staging folder exists),
        # however long a loaded machine takes to get there
        while victim is None and proc.poll() is None and time.monotonic() < deadline:
            workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                       if "--multiprocessing-fork" in c.cmdline()]  # fmt: skip
            started = [p for s in sessions for p in (s / "derived").glob(".masks.*-staging")]
            if workers and started:
                victim = workers[0]
            else:
                time.sleep(0.02)
        assert victim is not None, "the batch ended before a worker was seen"
        victim.send_signal(signal.SIGKILL)  # what the OOM killer does
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "BrokenProcessPool" not in err
    result = json.loads(out)
    assert result["done"] == 2 and not result["failed"]
    table = pd.read_parquet(tmp_path / "table.parquet")
    assert list(table["status"]) == ["done", "done"]


def test_record_killed_in_its_first_seconds_leaves_a_readable_session(tmp_path):
    for k, delay in enumerate([RNG.uniform(0.3, 1.2), RNG.uniform(1.2, 3.0)]):
        out = tmp_path / f"r{k}"
        _killed_after(delay, "record", "--camera", "sim", "--can", "sim", "--duration-s", "20",
                      "--out", str(out), "--quiet")  # fmt: skip
        if not (out / "session.json").exists():
            continue  # killed before the manifest: no session was started
        reader = SessionReader(out)
        rows = list(reader.index_rows())
        frames = list(reader.frames())
        assert len(frames) == len(rows)  # every indexed frame reads
        assert set(reader.problems.counts) <= {"truncated_index"}  # at worst a row cut mid-write
        if (out / "can.blf").exists():
            result = CanReadResult()
            list(read_blf(out / "can.blf", result))
            assert "can_log_unreadable" not in result.problems.counts  # valid from the start
        info = _run("info", str(out), "--json")
        assert info.returncode == 0, info.stderr
        again = _run("process", str(out), "--no-report", "--json", "--quiet")
        lines = again.stderr.strip().splitlines()
        assert again.returncode == 0 or (again.returncode == 2 and len(lines) == 1), again.stderr


def _dataset(ds: Path) -> tuple[dict, pd.DataFrame]:
    info = json.loads((ds / "meta/info.json").read_text())
    files = sorted((ds / "data").glob("*/*.parquet"))
    data = pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)
    return info, data


def test_export_killed_anywhere_then_rerun_equals_an_uninterrupted_export(tmp_path):
    sessions = [write_demo_session(tmp_path / f"s{i}", n_frames=40, seed=i) for i in range(3)]
    argv = ["export", "lerobot", *map(str, sessions), "--codec", "h264", "--json"]
    length_s = _timed(*argv, "--out", str(tmp_path / "ref"))
    expected_info, expected_data = _dataset(tmp_path / "ref")
    for k, frac in enumerate(RNG.uniform(0.3, 1.1, size=3)):
        ds = tmp_path / f"ds{k}"
        _killed_after(frac * length_s, *argv, "--out", str(ds))
        if not ds.exists():  # killed before the final rename: run it again
            done = _run(*argv, "--out", str(ds))
            assert done.returncode == 0, done.stderr
        info, data = _dataset(ds)
        assert info == expected_info
        pd.testing.assert_frame_equal(data, expected_data)
        left = [p.name for p in tmp_path.glob(f".{ds.name}.*") if "kerchief-lock" not in p.name]
        assert left == []  # the dead export's staging folder is gone
        videos = sorted(p.relative_to(ds) for p in ds.rglob("*.mp4"))
        ref_videos = (tmp_path / "ref").rglob("*.mp4")
        assert videos == sorted(p.relative_to(tmp_path / "ref") for p in ref_videos)
