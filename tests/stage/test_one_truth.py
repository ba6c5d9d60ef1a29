"""One truth: live, replay and process measure a frame the same way (exact equality).

A twin session is run live (real time, with ``--record``), and the recorded session is then
processed and replayed; every frame they share has the identical unfolding, bit for bit.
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


def _cli(capsys, *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """``kerchief live --camera sim --record S --save live.rrd``, then ``process S``."""
    root = tmp_path_factory.mktemp("one-truth")
    session, rrd = root / "session", root / "live.rrd"
    out = io.StringIO()  # a module fixture cannot use capsys: capture by hand
    argv = ["live", "--camera", "sim", "--can", "sim", "--duration-s", "3",
            "--record", str(session), "--save", str(rrd), "--no-viewer",
            "--queue-size", "1000", "--json"]  # fmt: skip
    with contextlib.redirect_stdout(out):
        assert main(argv) == 0
    live = json.loads(out.getvalue())
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["process", str(session), "--no-report", "--json"]) == 0
    return session, rrd, live


def _measured(rrd) -> pd.Series:
    return rrd_scalars(read_rrd(rrd)[L.UNFOLDING_MEASURED])


def test_live_and_process_give_identical_unfolding(live_run):
    session, rrd, live = live_run
    assert live["recorded"] == str(session) and live["frames_logged"] >= 60
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet").set_index("frame_index")
    shown = _measured(rrd)
    both = shown.index.intersection(metrics.index)
    # with a queue this deep the live stages kept up: every recorded frame was measured live
    assert len(both) == live["frames_logged"] == len(metrics), (live, len(metrics))
    live_values = shown.loc[both].to_numpy()
    process_values = metrics.loc[both, "unfolding"].to_numpy()
    assert np.isfinite(process_values).sum() >= 0.9 * len(both)
    np.testing.assert_array_equal(live_values, process_values)


def test_replay_at_speed_zero_processes_every_frame_and_equals_process(live_run, tmp_path, capsys):
    session, _, _ = live_run
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet").set_index("frame_index")
    out = tmp_path / "replay.rrd"
    result = _cli(capsys, "live", "--replay", str(session), "--speed", "0", "--queue-size", "1",
                  "--save", str(out), "--no-viewer")  # fmt: skip
    # back-pressure: a one-frame queue at full speed still hands every frame on
    assert result["dropped_frames"] == 0
    assert result["frames_logged"] == result["frames_in"] == len(metrics)
    shown = _measured(out)
    np.testing.assert_array_equal(shown.index.to_numpy(), metrics.index.to_numpy())
    np.testing.assert_array_equal(shown.to_numpy(), metrics["unfolding"].to_numpy())


def test_segment_masks_are_the_masks_process_measured(live_run, tmp_path, capsys):
    from kerchief.sinks.mask_store import iter_masks

    session, _, _ = live_run
    processed = {i: m for i, _, m in iter_masks(session / "derived" / "masks")}
    copy = tmp_path / "s"
    shutil.copytree(session, copy, ignore=shutil.ignore_patterns("derived"))
    result = _cli(capsys, "segment", str(copy))
    assert result["frames"] == len(processed)
    for i, _, mask in iter_masks(copy / "derived" / "masks"):
        np.testing.assert_array_equal(mask, processed[i])
