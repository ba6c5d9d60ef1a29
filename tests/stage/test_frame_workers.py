"""The stage's workers (each taking a frame the whole way: decoding, registration, the
segmenter and the wrist replay in turn, the area) give the frames, problems and counts that
reading the session in order gives, in the same order, and the rows the stage gives frame
by frame, however many workers (damaged frames side by side, damaged index rows between
them); an error surfaces at its frame, and leaving early stops every worker."""

from __future__ import annotations

import numpy as np
import pytest
from tests.session_copies import copy_session

from kerchief.capture.session_reader import SessionReader
from kerchief.stage.measure import REGISTERED, Calibration
from kerchief.stage.options import ProcessOptions
from kerchief.stage.prepare import frame_loads, iter_frame_records, prepare_session


@pytest.fixture(scope="module")
def damaged(small_twin_session, tmp_path_factory):
    """Three corrupt frames in a row, a cut depth file, a missing one, a repeated, a
    malformed and a backwards index row between them, 19 corrupt frames more (past the
    messages kept per kind), and a truncated last row."""
    session = copy_session(small_twin_session, tmp_path_factory.mktemp("dec") / "s")
    lines = (session / "frames.csv").read_text().splitlines(keepends=True)
    rows = [line.rstrip("\n").split(",") for line in lines[1:]]
    for k in (3, 4, 5, *range(8, 27)):
        (session / rows[k][3]).write_bytes(b"\xff\xd8 not a jpeg")
    depth = session / rows[6][4]
    depth.write_bytes(depth.read_bytes()[:200])
    (session / rows[7][4]).unlink()
    body = lines[1:]
    body.insert(5, lines[3])  # frame 2 listed again
    body.insert(8, "not,a,row\n")
    back = rows[1][:]
    back[0] = "900"
    body.insert(11, ",".join(back) + "\n")  # host time before its predecessor's
    text = lines[0] + "".join(body)
    (session / "frames.csv").write_text(text[:-7])  # the last row cut
    return session


def _records(session, workers, register=True):
    options = ProcessOptions(register_depth=register)
    prepared = prepare_session(session, options)
    records = list(iter_frame_records(prepared, options, workers=workers))
    return records, prepared.reader.problems


def _same(a, b):
    return a == b or (a != a and b != b)  # NaN is NaN


@pytest.mark.parametrize(("workers", "register"), [(1, True), (2, True), (3, True), (2, False)])
def test_workers_give_what_reading_in_order_gives(damaged, workers, register):
    calibration = Calibration.from_manifest(SessionReader(damaged).manifest)
    assert calibration.needs_registration
    reader = SessionReader(damaged)
    want_frames = list(reader.frames())  # decoded in order, one by one, no stage
    want_problems = reader.problems
    serial, serial_problems = _records(damaged, 0, register)  # frame by frame, no workers
    got, got_problems = _records(damaged, workers, register)
    assert [r.frame.index for r in got] == [f.index for f in want_frames]
    for a, b, frame in zip(got, serial, want_frames, strict=True):
        assert np.array_equal(a.frame.color, frame.color)
        want_depth = calibration.registered(frame) if register else frame
        assert np.array_equal(a.frame.depth, want_depth.depth)
        assert (REGISTERED in a.frame.flags) == register
        assert np.array_equal(a.mask, b.mask)
        assert a.values.keys() == b.values.keys()
        assert all(_same(a.values[k], b.values[k]) for k in a.values), a.frame.index
    assert got_problems.messages == want_problems.messages == serial_problems.messages
    assert got_problems.counts == want_problems.counts == serial_problems.counts
    kinds = set(want_problems.counts)
    assert {"corrupt_frame", "truncated_index", "malformed_index_row"} <= kinds
    assert want_problems.counts["corrupt_frame"] > 20  # past the messages kept per kind


def _frame_threads():
    import threading

    return [t for t in threading.enumerate() if t.name.startswith("kerchief-frame")]


def test_leaving_early_stops_the_workers(damaged):
    options = ProcessOptions()
    records = iter_frame_records(prepare_session(damaged, options), options)
    assert next(records).frame.index == 0
    records.close()
    assert not _frame_threads()


class _Fails:
    """A segmenter that fails on the frame with index ``bad``."""

    def __init__(self, inner, bad):
        self.inner, self.bad = inner, bad

    def segment(self, frames, prompt=None):
        for result in self.inner.segment(frames, prompt):
            if result.frame.index == self.bad:
                raise RuntimeError(f"segmenter failed on frame {self.bad}")
            yield result


def test_an_error_surfaces_at_its_frame_and_stops_the_workers(small_twin_session):
    from kerchief.stage.options import make_segmenter

    options = ProcessOptions()
    prepared = prepare_session(small_twin_session, options)
    segmenter = _Fails(
        make_segmenter(options, depth_scale_m=prepared.calibration.depth.depth_scale), 5
    )
    seen = []
    with pytest.raises(RuntimeError, match="frame 5"):
        for record in iter_frame_records(prepared, options, segmenter=segmenter):
            seen.append(record.frame.index)
    assert seen == [0, 1, 2, 3, 4]
    assert not _frame_threads()


class _ReadsAhead:
    """A segmenter that reads two frames before its first result."""

    def segment(self, frames, prompt=None):
        frames = iter(frames)
        next(frames), next(frames)
        yield from ()


def test_a_segmenter_that_reads_ahead_is_refused(small_twin_session):
    from kerchief.errors import ConfigError

    options = ProcessOptions()
    prepared = prepare_session(small_twin_session, options)
    with pytest.raises(ConfigError, match="a frame at a time"):
        list(iter_frame_records(prepared, options, segmenter=_ReadsAhead()))
    assert not _frame_threads()


def test_frame_loads_end_with_the_index_problems(damaged):
    reader = SessionReader(damaged)
    loads = list(frame_loads(reader))
    frame, problems = loads[-1]()
    assert frame is None and [kind for kind, _ in problems] == ["truncated_index"]
