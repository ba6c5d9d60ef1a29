"""Frames decoded ahead in threads are the frames, problems and counts that reading the
session in order gives, in the same order, however many threads decode (damaged frames side
by side, damaged index rows between them)."""

from __future__ import annotations

import numpy as np
import pytest
from tests.session_copies import copy_session

from kerchief.capture.session_reader import SessionReader
from kerchief.stage.measure import REGISTERED, Calibration
from kerchief.stage.prepare import decoded_frames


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


def _read(session, decode):
    reader = SessionReader(session)
    frames = list(decode(reader))
    return frames, reader.problems


@pytest.mark.parametrize(("workers", "register"), [(1, False), (2, False), (3, False), (2, True)])
def test_threads_decode_what_reading_in_order_gives(damaged, workers, register):
    calibration = Calibration.from_manifest(SessionReader(damaged).manifest)
    assert calibration.needs_registration
    cal = calibration if register else None
    want, want_problems = _read(damaged, lambda r: r.frames())
    if register:  # each frame registered after reading, one by one
        want = [calibration.registered(f) for f in want]
    got, got_problems = _read(damaged, lambda r: decoded_frames(r, workers, register=cal))
    assert [f.index for f in got] == [f.index for f in want]
    for a, b in zip(got, want, strict=True):
        assert (a.t_ns, a.device_t_ns, a.flags) == (b.t_ns, b.device_t_ns, b.flags)
        assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    assert all((REGISTERED in f.flags) == register for f in got)
    assert got_problems.messages == want_problems.messages
    assert got_problems.counts == want_problems.counts
    kinds = set(want_problems.counts)
    assert {"corrupt_frame", "truncated_index", "malformed_index_row"} <= kinds
    assert want_problems.counts["corrupt_frame"] > 20  # past the messages kept per kind


def test_leaving_early_stops_the_decoding_threads(damaged):
    import threading

    reader = SessionReader(damaged)
    frames = decoded_frames(reader, 2)
    assert next(frames).index == 0
    frames.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("kerchief-decode")]
