"""``export_table``: every session's per-frame metrics in one parquet table.

Columns: ``session`` (folder name), ``session_path``, ``strategy``, ``fps``, then the
session's metrics columns as :mod:`kerchief.pipelines` wrote them. Sessions whose tables
have different columns are unioned (missing values are null/NaN). Written atomically.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from kerchief.datasets.session_input import open_session
from kerchief.errors import ConfigError
from kerchief.fileio.atomic import atomic_path

SESSION_COLUMNS = ("session", "session_path", "strategy", "fps")


def export_table(
    sessions: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    *,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write one table of all sessions' frames to ``out`` (.parquet); returns a summary."""
    if not sessions:
        raise ConfigError("no session folders given")
    out = Path(out)
    if out.suffix != ".parquet":
        raise ConfigError(f"--out must name a .parquet file, got {out}")
    if out.exists() and not overwrite:
        raise ConfigError(f"{out}: exists; pass --overwrite or choose another --out")
    names: dict[str, Path] = {}
    parts = []
    for path in sessions:
        s = open_session(path)
        if s.name in names:
            raise ConfigError(
                f"{s.path} and {names[s.name]} share the folder name {s.name!r}; "
                "the table's session column would not tell them apart"
            )
        names[s.name] = s.path
        table = s.metrics.copy()
        head = pd.DataFrame(
            {
                "session": s.name,
                "session_path": str(s.path.resolve()),
                "strategy": s.manifest.strategy.name,
                "fps": float(s.manifest.camera.fps),
            },
            index=table.index,
        )
        parts.append(
            pd.concat([head, table.drop(columns=list(SESSION_COLUMNS), errors="ignore")], axis=1)
        )
    result = pd.concat(parts, ignore_index=True, sort=False)
    with atomic_path(out) as tmp:
        result.to_parquet(tmp, index=False)
    return {
        "out": str(out),
        "rows": len(result),
        "sessions": [{"session": n, "path": str(p)} for n, p in names.items()],
        "columns": list(result.columns),
    }
