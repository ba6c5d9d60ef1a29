"""A damaged metrics table is one clear DataError for export, never a pyarrow traceback."""

from __future__ import annotations

import pandas as pd
import pytest

from kerchief.cli import main
from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.session_input import open_session
from kerchief.errors import DataError


@pytest.fixture
def session(tmp_path):
    return write_demo_session(tmp_path / "a", n_frames=6, seed=0)


@pytest.mark.parametrize("where", ["middle and footer", "first page header"])
def test_flipped_bytes_in_the_metrics_table_are_a_one_line_error(session, tmp_path, capsys, where):
    path = session / "derived/metrics.parquet"
    raw = bytearray(path.read_bytes())
    if where == "middle and footer":
        for k in range(len(raw) // 3, len(raw) // 3 + 64):
            raw[k] ^= 0xFF
        raw[-6] ^= 0xFF  # the footer length too
    else:  # pyarrow's message for this one spans several lines (found by the fuzz suite)
        for k in range(5):
            raw[k] ^= 0x01
    path.write_bytes(bytes(raw))
    with pytest.raises(DataError, match="metrics.parquet: unreadable"):
        open_session(session)
    code = main(["export", "lerobot", str(session), "--out", str(tmp_path / "ds"), "--no-process"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "unreadable" in err
    assert not (tmp_path / "ds").exists()


def test_foreign_tables_and_links_out_are_refused(session, tmp_path):
    path = session / "derived/metrics.parquet"
    pd.DataFrame({"frame_index": [0.5, 1.5]}).to_parquet(path)
    with pytest.raises(DataError, match="not integers"):
        open_session(session)
    outside = tmp_path / "elsewhere.parquet"
    pd.DataFrame({"frame_index": [0, 1]}).to_parquet(outside)
    path.unlink()
    path.symlink_to(outside)
    with pytest.raises(DataError, match="link to outside the session"):
        open_session(session)
