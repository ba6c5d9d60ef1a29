"""The Rerun recording of a session, read back with Rerun's own reader (rerun.chunk.RrdReader)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from kerchief.errors import DataError, SessionError
from kerchief.metrics.series import mean_and_cv
from kerchief.processing.process import process_session
from kerchief.sinks import rerun_layout as L
from kerchief.sinks.rerun_session import read_rrd, rrd_column, rrd_scalars
from kerchief.sinks.rerun_sink import RerunSink, RunningCV
from session_copies import copy_session

DOCUMENTED = {
    L.CAMERA, L.RGB, L.DEPTH, L.MASK, L.WRIST, L.WRIST_END, L.TIP_MEASURED, L.TIP_COMMANDED,
    L.CLOTH_SIM, L.CLOTH_SPRINGS, L.CLOTH_TETHERS, L.CLOTH_CONTACT, L.UNFOLDING_MEASURED,
    L.UNFOLDING_SIMULATED, L.TRACKING_ERROR, L.STEADY_CV, L.DROPPED_CAMERA,
}  # fmt: skip


@pytest.fixture(scope="module")
def processed(small_twin_session, tmp_path_factory):
    """The shared 1 s twin session (small camera), copied and processed with --rrd."""
    root = copy_session(small_twin_session, tmp_path_factory.mktemp("rerun") / "twin")
    process_session(root, rrd=True, write_report=False)
    return root


def _check_recording(path, table: pd.DataFrame) -> dict:
    chunks = read_rrd(path)
    assert set(chunks) >= DOCUMENTED, DOCUMENTED - set(chunks)
    frames = table["frame_index"].to_numpy()
    measured = rrd_scalars(chunks[L.UNFOLDING_MEASURED])
    assert list(measured.index) == list(frames)  # every frame, once, in order
    np.testing.assert_array_equal(measured.to_numpy(), table["unfolding"].to_numpy())
    simulated = rrd_scalars(chunks[L.UNFOLDING_SIMULATED])
    np.testing.assert_array_equal(simulated.to_numpy(), table["sim_unfolding"].to_numpy())
    error = rrd_scalars(chunks[L.TRACKING_ERROR])
    np.testing.assert_array_equal(error.to_numpy(), table["tracking_error_mm"].to_numpy())
    for path_ in (L.RGB, L.DEPTH, L.MASK):
        rows = sum(c.num_rows for c in chunks[path_] if not c.is_static)
        assert rows == len(frames), path_
    capture = rrd_column(chunks[L.UNFOLDING_MEASURED], "Scalars:scalars", timeline="capture_time")
    t = pd.to_datetime(capture["capture_time"]).astype("int64").to_numpy()
    np.testing.assert_array_equal(np.sort(t), table["t_ns"].to_numpy())
    assert all(c.is_static for c in chunks[L.CAMERA])  # calibration logged once, static
    return chunks


def test_process_rrd_matches_metrics_table(processed):
    table = pd.read_parquet(processed / "derived" / "metrics.parquet")
    assert table["sim_unfolding"].notna().any() and table["unfolding"].notna().all()
    chunks = _check_recording(processed / "derived" / "session.rrd", table)
    sim = rrd_column(chunks[L.CLOTH_SIM], "Points3D:positions")
    assert len(sim) == table["sim_unfolding"].notna().sum() and len(sim["value"].iloc[0]) == 8


def test_pinhole_is_the_manifests_colour_intrinsics(processed):
    from kerchief.capture.manifest import read_manifest

    k = read_manifest(processed).camera.color
    chunks = read_rrd(processed / "derived" / "session.rrd")
    image_from_camera = rrd_column(
        chunks[L.CAMERA], "Pinhole:image_from_camera", "rerun.controls.RowId"
    )
    m = np.asarray(image_from_camera["value"].iloc[0], float).reshape(3, 3).T  # column-major
    np.testing.assert_allclose(m, [[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]], rtol=1e-6)


def test_running_cv_is_the_cv_of_the_trailing_window():
    cv = RunningCV(window_s=0.1)
    values = [1.0, 2.0, 3.0, math.nan, 5.0, 6.0]
    out = [cv.push(i * 40_000_000, v) for i, v in enumerate(values)]  # 40 ms apart
    assert math.isnan(out[0])  # one value: no CV
    assert out[2] == pytest.approx(mean_and_cv(np.array([1.0, 2.0, 3.0]))[1])
    assert out[4] == pytest.approx(mean_and_cv(np.array([3.0, 5.0]))[1])  # t=160ms keeps >60ms
    assert out[5] == pytest.approx(mean_and_cv(np.array([5.0, 6.0]))[1])


def test_file_appears_only_when_complete(processed, tmp_path):
    from kerchief.capture.manifest import read_manifest
    from kerchief.types import SessionContext

    target = tmp_path / "x.rrd"
    sink = RerunSink(target)
    sink.open(SessionContext(str(processed), read_manifest(processed), 30.0))
    assert not target.exists() and len(list(tmp_path.glob(".x.rrd.*.tmp.rrd"))) == 1
    sink.abort()
    assert not list(tmp_path.iterdir())


def test_bad_inputs_have_clear_messages(tmp_path, processed):
    with pytest.raises(DataError, match="needs a target"):
        RerunSink()
    with pytest.raises(DataError, match="positive number of seconds"):
        RunningCV(0.0)
    cut = tmp_path / "cut.rrd"
    data = (processed / "derived" / "session.rrd").read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(DataError, match="not a readable Rerun recording"):
        read_rrd(cut)
    with pytest.raises(SessionError, match="no such recording"):
        read_rrd(tmp_path / "missing.rrd")


def test_a_viewer_that_does_not_answer_is_one_line_not_a_traceback(tmp_path):
    import socket

    from kerchief.sinks.rerun_viewer import ViewerError, take_screenshot

    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ViewerError, match="did not answer") as info:
        take_screenshot(f"rerun+http://127.0.0.1:{port}/proxy", tmp_path / "x.png", timeout_s=2)
    assert "\n" not in str(info.value) and not (tmp_path / "x.png").exists()
