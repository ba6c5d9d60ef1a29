"""``kerchief export table``: all sessions' per-frame metrics in one parquet table."""

from __future__ import annotations

import pandas as pd
import pytest

from kerchief.cli import main
from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.table_export import export_table
from kerchief.errors import ConfigError


def test_table_has_every_frame_with_session_columns(tmp_path):
    a = write_demo_session(tmp_path / "a", n_frames=7, seed=0, strategy="accel")
    b = write_demo_session(tmp_path / "b", n_frames=5, seed=1, strategy="throw", drop=(2,))
    out = tmp_path / "all.parquet"
    summary = export_table([a, b], out)
    table = pd.read_parquet(out)
    assert summary["rows"] == len(table) == 7 + 4
    assert list(table.columns[:4]) == ["session", "session_path", "strategy", "fps"]
    for path, name, strategy in ((a, "a", "accel"), (b, "b", "throw")):
        part = table[table.session == name].reset_index(drop=True)
        truth = pd.read_parquet(path / "derived/metrics.parquet")
        pd.testing.assert_frame_equal(part[truth.columns], truth)
        assert set(part.strategy) == {strategy} and set(part.fps) == {30.0}


def test_table_bad_inputs(tmp_path):
    a = write_demo_session(tmp_path / "x" / "s", n_frames=3)
    twin = write_demo_session(tmp_path / "y" / "s", n_frames=3)
    with pytest.raises(ConfigError, match="share the folder name 's'"):
        export_table([a, twin], tmp_path / "t.parquet")
    with pytest.raises(ConfigError, match=r"must name a \.parquet file"):
        export_table([a], tmp_path / "t.csv")
    export_table([a], tmp_path / "t.parquet")
    with pytest.raises(ConfigError, match="--overwrite"):
        export_table([a], tmp_path / "t.parquet")
    raw = write_demo_session(tmp_path / "raw", n_frames=3, with_metrics=False)
    assert (
        main(["export", "table", str(raw), "--out", str(tmp_path / "r.parquet"), "--no-process"])
        == 2
    )
