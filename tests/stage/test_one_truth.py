"""One truth: live, replay and process give every frame the same row (exact equality).

A 5 s D435-twin session (160x120, set by a rig file) is run live in real time with
``--record`` and ``--metrics``; the recorded session is then processed, and replayed at
``--speed 0``. Every column of the live table and of the replay's equals process's
``metrics.parquet`` bit for bit, NaN positions included: the wrist signals, the fingertip
and tracking error, the simulator's prediction and the flags come from the one session
timeline in all three.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from kerchief.cli import main
from kerchief.sinks import rerun_layout as L
from kerchief.sinks.rerun_session import read_rrd, rrd_scalars
from kerchief.types import METRICS_COLUMNS

RIG = """name = "one-truth twin"
[camera]
width = 160
height = 120
"""


def _cli(capsys, *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


def _quiet(argv: list[str]) -> dict:
    out = io.StringIO()  # a module fixture cannot use capsys: capture by hand
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    return json.loads(out.getvalue())


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """``kerchief live --camera sim --record S --metrics live.parquet``, then ``process S``."""
    root = tmp_path_factory.mktemp("one-truth")
    rig = root / "rig.toml"
    rig.write_text(RIG, encoding="utf-8")
    session, rrd, table = root / "session", root / "live.rrd", root / "live.parquet"
    live = _quiet(["live", "--camera", "sim", "--can", "sim", "--duration-s", "5",
                   "--rig", str(rig), "--record", str(session), "--save", str(rrd),
                   "--metrics", str(table), "--no-viewer", "--queue-size", "1000",
                   "--json"])  # fmt: skip
    _quiet(["process", str(session), "--no-report", "--json"])
    return session, rrd, pd.read_parquet(table), live


def _process_table(session) -> pd.DataFrame:
    return pd.read_parquet(session / "derived" / "metrics.parquet")


def _assert_every_column_equal(table: pd.DataFrame, reference: pd.DataFrame) -> None:
    assert list(table.columns) == list(reference.columns) == list(METRICS_COLUMNS)
    assert len(table) == len(reference)
    for name in METRICS_COLUMNS:
        np.testing.assert_array_equal(
            table[name].to_numpy(), reference[name].to_numpy(), err_msg=f"column {name}"
        )


def test_live_and_process_give_identical_tables(live_run):
    session, _, live_table, live = live_run
    metrics = _process_table(session)
    assert live["recorded"] == str(session) and live["dropped_frames"] == 0
    # 5 s at 30 fps: every recorded frame was measured live (the queue is deep enough)
    assert len(metrics) == live["frames_logged"] >= 130
    # not vacuous: the wrist, tracking and simulator columns carry numbers
    for name in ("unfolding", "tracking_error_mm", "sim_unfolding", "meas_alpha_rad"):
        assert np.isfinite(metrics[name]).mean() >= 0.9, name
    _assert_every_column_equal(live_table, metrics)


def test_the_dashboard_shows_the_table_values(live_run):
    session, rrd, _, _ = live_run
    metrics = _process_table(session).set_index("frame_index")
    recording = read_rrd(rrd)
    for path, name in ((L.UNFOLDING_MEASURED, "unfolding"),
                       (L.TRACKING_ERROR, "tracking_error_mm")):  # fmt: skip
        shown = rrd_scalars(recording[path])
        np.testing.assert_array_equal(shown.to_numpy(), metrics.loc[shown.index, name].to_numpy())


def test_replay_at_speed_zero_equals_process_in_every_column(live_run, tmp_path, capsys):
    session, _, _, _ = live_run
    metrics = _process_table(session)
    out = tmp_path / "replay.parquet"
    result = _cli(capsys, "live", "--replay", str(session), "--speed", "0", "--queue-size", "1",
                  "--metrics", str(out), "--no-viewer")  # fmt: skip
    # back-pressure: a one-frame queue at full speed still hands every frame on
    assert result["dropped_frames"] == 0
    assert result["frames_logged"] == result["frames_in"] == len(metrics)
    _assert_every_column_equal(pd.read_parquet(out), metrics)


def test_segment_masks_are_the_masks_process_measured(live_run, tmp_path, capsys):
    from kerchief.sinks.mask_store import iter_masks

    session, _, _, _ = live_run
    processed = {i: m for i, _, m in iter_masks(session / "derived" / "masks")}
    copy = tmp_path / "s"
    shutil.copytree(session, copy, ignore=shutil.ignore_patterns("derived"))
    result = _cli(capsys, "segment", str(copy))
    assert result["frames"] == len(processed)
    for i, _, mask in iter_masks(copy / "derived" / "masks"):
        np.testing.assert_array_equal(mask, processed[i])
