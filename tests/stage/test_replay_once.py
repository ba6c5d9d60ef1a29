"""A recorded session's CAN log is read once: the preparation decodes it, the replay pushes
windows of those columns, so a damaged log's problems are named once (reading it a second
time for the replay named a cut log's missing end twice)."""

from __future__ import annotations

import shutil

from kerchief.capture.can_io import CAN_LOG_NAME
from kerchief.stage.options import ProcessOptions
from kerchief.stage.prepare import RecordedContext, prepare_session


def test_a_cut_log_is_read_once_and_its_damage_named_once(small_twin_session, tmp_path):
    session = tmp_path / "s"
    shutil.copytree(small_twin_session, session)
    blf = session / CAN_LOG_NAME
    data = blf.read_bytes()
    blf.write_bytes(data[: int(len(data) * 0.7)])
    options = ProcessOptions(simulate=False)
    prepared = prepare_session(session, options)
    context = RecordedContext(prepared, options)
    frames = prepared.reader.frames()
    values = [context.signals(f, context.time_ns(f))[0] for f in frames]
    counts = prepared.reader.problems.counts
    assert counts["can_log_truncated"] == 1 and prepared.reader.can_result.count > 0
    assert prepared.can_columns.messages == prepared.reader.can_result.count
    assert any(v["joint_1_rad"] == v["joint_1_rad"] for v in values)  # some rows replayed
