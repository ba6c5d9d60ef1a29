"""Batch processing: isolation of a broken session, resumability, and surviving SIGKILL."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from kerchief.cli import main


@pytest.fixture(scope="module")
def template(small_twin_session) -> Path:
    """The run's shared small twin session (conftest, recorded once): what is checked here
    (isolation, resume, a kill mid-masks) does not depend on a session's length or frame
    size. Only copied (``_copies``), never written."""
    return small_twin_session


def _copies(template: Path, root: Path, n: int) -> list[Path]:
    out = []
    for k in range(n):
        dst = root / f"s{k}"
        shutil.copytree(template, dst, ignore=shutil.ignore_patterns("derived"))
        out.append(dst)
    return out


def _damage_manifest(session: Path) -> None:
    data = json.loads((session / "session.json").read_text())
    data["camera"]["fps"] = -30
    (session / "session.json").write_text(json.dumps(data))


def _partials(sessions: list[Path]) -> list[Path]:
    return [p for s in sessions for p in (s / "derived").rglob(".*.tmp*")]


def _staging(sessions: list[Path]) -> list[Path]:
    """Output folders being built (``.masks.PID-staging``, fileio.atomic.staging_dir)."""
    return [p for s in sessions for p in (s / "derived").glob(".*-staging")]


def test_broken_session_is_reported_and_resume_redoes_nothing(
    template, tmp_path, capsys, monkeypatch
):
    sessions = _copies(template, tmp_path, 5)
    _damage_manifest(sessions[2])
    table = tmp_path / "table"
    args = [
        "batch",
        *map(str, sessions),
        "--jobs",
        "2",
        "--json",
        "--no-sim",
        "--table",
        str(table),
    ]
    assert main(args) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["done"] == 4 and len(out["failed"]) == 1
    failure = out["failed"][0]
    assert failure["session"] == str(sessions[2])
    assert "camera.fps" in failure["error"]
    rows = pd.read_parquet(table.with_suffix(".parquet"))
    assert list(rows["status"]) == ["done", "done", "failed", "done", "done"]
    assert table.with_suffix(".csv").is_file()
    stamps = {
        s: (s / "derived" / "metrics.parquet").stat().st_mtime_ns
        for s in sessions
        if s != sessions[2]
    }

    assert main([*args, "--resume"]) == 1
    again = json.loads(capsys.readouterr().out)
    assert again["skipped"] == 4 and again["done"] == 0
    for s, stamp in stamps.items():
        assert (s / "derived" / "metrics.parquet").stat().st_mtime_ns == stamp
    # a changed option changes the inputs hash: the session is processed again; without
    # --table the table and its page go beside the sessions, not into the current folder
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["batch", str(sessions[0]), "--json", "--no-sim", "--seed", "1", "--resume"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["done"] == 1
    assert out["table"]["parquet"] == str(tmp_path / "batch_summary.parquet")
    assert (tmp_path / "batch_summary.html").is_file() and list(elsewhere.iterdir()) == []


def test_batch_killed_with_sigkill_resumes_to_completion(template, tmp_path, capsys):
    sessions = _copies(template, tmp_path, 4)
    cmd = [sys.executable, "-m", "kerchief.cli", "batch", *map(str, sessions), "--jobs", "2",
           "--json", "--table", str(tmp_path / "t")]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    # kill while a session's masks are half written (their staging folder exists), however
    # long a loaded machine takes to get there, so the resume meets a partial output
    while time.monotonic() < deadline and not _staging(sessions):
        assert proc.poll() is None, "the batch ended before it could be killed"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    complete_before = sum((s / "derived" / "summary.json").exists() for s in sessions)
    assert complete_before < len(sessions), "the batch finished before it could be killed"

    assert main(["batch", *map(str, sessions), "--jobs", "2", "--resume", "--json",
                 "--table", str(tmp_path / "t")]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["done"] + out["skipped"] == len(sessions)
    assert out["skipped"] == complete_before
    assert _partials(sessions) == [] and _staging(sessions) == []
    for s in sessions:
        summary = json.loads((s / "derived" / "summary.json").read_text())
        assert summary["inputs_hash"]
        assert len(pd.read_parquet(s / "derived" / "metrics.parquet")) == summary["frames"]


def test_batch_bad_arguments(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "nope")]) == 2
    assert "no such session folder" in capsys.readouterr().err
    assert main(["batch", str(tmp_path), "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err
