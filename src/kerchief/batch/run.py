"""Process many sessions: parallel, resumable, one broken session never stops the rest.

Resumability: each processed session's ``derived/summary.json`` records the hash of its
inputs (manifest, frame index, CAN log, the frame files' names and sizes) and of the
processing options. A session whose stored hash matches is skipped. Every output is
written atomically, and temp files a killed run left behind are removed before a session
is processed again, so a batch killed with SIGKILL and resumed leaves nothing partial.
"""

from __future__ import annotations

import functools
import json
import os
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from kerchief.errors import ConfigError, KerchiefError, OutputBusy
from kerchief.executors.local import WorkerDied, map_processes
from kerchief.fileio.atomic import atomic_path
from kerchief.fileio.safe_io import escaped
from kerchief.processing.resume import (
    SUMMARY_NAME,
    inputs_hash,
    is_up_to_date,
    remove_stale_temp_files,
)

TABLE_COLUMNS = (
    "frames",
    "frames_used",
    "unfolding_steady_mean",
    "unfolding_cv",
    "t90_s",
    "tracking_rmse_mm",
    "tracking_r2",
)


@dataclass
class SessionOutcome:
    session: str
    status: str  # "done", "skipped", "busy" (another run holds its lock) or "failed"
    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


@dataclass
class BatchResult:
    outcomes: list[SessionOutcome]

    @property
    def failed(self) -> list[SessionOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]

    def table(self) -> pd.DataFrame:
        rows = []
        for o in self.outcomes:
            row: dict[str, Any] = {"session": o.session, "status": o.status}
            for key in TABLE_COLUMNS:
                row[key] = o.summary.get(key)
            sim = o.summary.get("sim") or {}
            comparison = o.summary.get("comparison") or {}
            row["sim_unfolding_steady_mean"] = sim.get("unfolding_steady_mean")
            row["sim_unfolding_rmse"] = comparison.get("unfolding_rmse")
            row["error"] = o.error
            rows.append(row)
        return pd.DataFrame(rows)

    def to_dict(self) -> dict[str, Any]:
        return {
            "sessions": len(self.outcomes),
            "done": sum(o.status == "done" for o in self.outcomes),
            "skipped": sum(o.status == "skipped" for o in self.outcomes),
            "busy": sum(o.status == "busy" for o in self.outcomes),
            "failed": [{"session": o.session, "error": o.error} for o in self.failed],
            "results": [
                {"session": o.session, "status": o.status, "summary": o.summary}
                for o in self.outcomes
            ],
        }


def _run_one(
    process: Callable[..., dict[str, Any]],
    session_dir: str,
    options: dict[str, Any] | None = None,
    resume: bool = False,
) -> SessionOutcome:
    """Worker body: never raises, so one broken session cannot take the pool down."""
    path = Path(session_dir)
    options = options or {}
    try:
        remove_stale_temp_files(path)  # also where the session is then skipped
        digest = inputs_hash(path, options)
        if resume and is_up_to_date(path, digest):
            summary = json.loads((path / "derived" / SUMMARY_NAME).read_text())
            return SessionOutcome(str(path), "skipped", summary)
        summary = process(path, inputs_hash=digest, **options)
        return SessionOutcome(str(path), "done", summary)
    except OutputBusy as exc:  # another run is processing it now: not a failure of the session
        return SessionOutcome(str(path), "busy", error=str(exc))
    except KerchiefError as exc:
        return SessionOutcome(str(path), "failed", error=str(exc))
    except Exception as exc:  # noqa: BLE001 - reported per session, the batch goes on
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return SessionOutcome(str(path), "failed", error=last)


def _outcome(session_dir: str, result: Any) -> SessionOutcome:
    if isinstance(result, WorkerDied):
        return SessionOutcome(session_dir, "failed", error=f"{result.describe()}; run it alone")
    return result


def run_batch(
    session_dirs: Sequence[str | os.PathLike],
    process: Callable[..., dict[str, Any]],
    options: dict[str, Any],
    jobs: int = 1,
    resume: bool = False,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> BatchResult:
    """Run ``process(session_dir, inputs_hash=..., **options)`` over sessions.

    ``jobs > 1`` uses local worker processes (:mod:`kerchief.executors.local`): a worker
    that dies (the OOM killer) costs its session one isolated retry, then that session is
    reported and the rest go on. ``progress`` wraps the stream of finished sessions (a
    tqdm factory, say). Outcomes come back in the order of ``session_dirs``.
    """
    dirs = _checked_dirs(session_dirs)
    work = functools.partial(_run_one, process, options=options, resume=resume)
    wrap = progress or (lambda it: it)
    stream = (_outcome(d, r) for d, r in map_processes(work, dirs, jobs))
    outcomes = {o.session: o for o in wrap(stream)}
    return BatchResult([outcomes[d] for d in dirs])


def _checked_dirs(session_dirs: Sequence[str | os.PathLike]) -> list[str]:
    dirs = [str(Path(d)) for d in session_dirs]
    if len(set(dirs)) != len(dirs):
        raise ConfigError("the same session folder is listed twice")
    return dirs


def check_table_target(out_stem: Path) -> None:
    """Refuse a ``--table`` whose files exist and are not a batch table kerchief wrote (the
    user's own CSV or parquet is never overwritten); checked before any session is run."""
    for path in (out_stem.with_suffix(".parquet"), out_stem.with_suffix(".csv")):
        if not (path.exists() or path.is_symlink()):
            continue
        if not _is_batch_table(path):
            raise ConfigError(
                f"--table {escaped(str(out_stem))}: {escaped(str(path))} exists and is not a "
                "kerchief batch table; it is not overwritten (choose another --table)"
            )


def _is_batch_table(path: Path) -> bool:
    if path.is_symlink() or not path.is_file():
        return False
    try:
        if path.suffix == ".csv":
            with open(path, "rb") as f:
                return f.readline(4096).startswith(b"session,status,")
        import pyarrow.parquet as pq

        return pq.read_schema(path).names[:2] == ["session", "status"]
    except (OSError, ValueError):
        return False


def write_batch_table(result: BatchResult, out_stem: Path) -> tuple[Path, Path]:
    """Write the cross-session table as ``<stem>.parquet`` and ``<stem>.csv`` atomically."""
    table = result.table()
    parquet, csv = out_stem.with_suffix(".parquet"), out_stem.with_suffix(".csv")
    with atomic_path(parquet) as tmp:
        table.to_parquet(tmp, index=False)
    with atomic_path(csv) as tmp:
        table.to_csv(tmp, index=False)
    return parquet, csv
