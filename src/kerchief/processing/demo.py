"""The demo: record a twin session, process it, return the summary and where the report is."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kerchief.errors import ConfigError
from kerchief.processing.process import process_session
from kerchief.processing.resume import inputs_hash
from kerchief.stage.options import ProcessOptions
from kerchief.twin.run import record_twin_session


def run_demo(
    out_dir: str | Path,
    duration_s: float = 10.0,
    strategy: str = "accel",
    seed: int = 0,
    on_record: Callable[[int, int, int], None] | None = None,
    on_frame: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Record ``duration_s`` of the synthetic twin into ``out_dir/session`` and process it.

    An earlier demo session in the same place is replaced (it is the demo's own output).
    """
    if not 1.0 <= duration_s <= 600.0:
        raise ConfigError(f"--duration-s must be within [1, 600], got {duration_s}")
    session = Path(out_dir) / "session"
    if session.exists():
        if not (session / "truth").is_dir():
            raise ConfigError(f"{session} exists and is not a demo session; choose another --out")
        shutil.rmtree(session)
    twin = record_twin_session(
        session, strategy, duration_s=duration_s, seed=seed, progress=on_record
    )
    options = ProcessOptions(seed=seed).to_dict()
    summary = process_session(
        session, inputs_hash=inputs_hash(session, options), on_frame=on_frame, **options
    )
    return {"session": str(session), "twin": twin.to_dict(), "summary": summary}
