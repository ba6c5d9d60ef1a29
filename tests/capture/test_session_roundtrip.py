import numpy as np
import pytest

from kerchief.capture.manifest import SessionManifest, default_camera
from kerchief.capture.session_reader import SessionReader
from kerchief.capture.session_writer import FRAMES_PER_CHUNK, SessionWriter
from kerchief.errors import SessionError
from kerchief.fileio.atomic import atomic_path, atomic_write_json

W, H = 64, 48


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth = rng.integers(0, 65535, (H, W), dtype=np.uint16)
        yield i, color, depth, 10_000_000_000 + i * 33_333_333, 500 + i * 33_333_000


def _write(path, n=6, color_format="png"):
    m = SessionManifest(camera=default_camera(W, H, color_format=color_format))
    frames = list(_frames(n))
    with SessionWriter(path, m, with_can=False) as w:
        for _i, c, d, host, dev in frames:
            w.write_frame(c, d, host, dev)
    return frames


def test_round_trip_is_exact_with_png(tmp_path):
    frames = _write(tmp_path / "s")
    r = SessionReader(tmp_path / "s")
    back = list(r.frames())
    assert len(back) == len(frames)
    for (i, c, d, host, dev), f in zip(frames, back, strict=True):
        assert (f.index, f.t_ns, f.device_t_ns) == (i, host, dev)
        np.testing.assert_array_equal(f.color, c)
        np.testing.assert_array_equal(f.depth, d)
    assert not r.problems


def test_jpeg_color_is_close_and_depth_exact(tmp_path):
    m = SessionManifest(camera=default_camera(W, H))
    color = np.zeros((H, W, 3), np.uint8)
    color[..., 0] = 200  # red
    depth = np.full((H, W), 1234, np.uint16)
    with SessionWriter(tmp_path, m, with_can=False) as w:
        w.write_frame(color, depth, 1)
    (f,) = SessionReader(tmp_path).frames()
    assert np.abs(f.color.astype(int) - color).max() <= 3  # RGB order kept
    np.testing.assert_array_equal(f.depth, depth)


def test_frames_go_into_chunk_folders(tmp_path):
    m = SessionManifest(camera=default_camera(W, H, color_format="png"))
    c, d = np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.uint16)
    with SessionWriter(tmp_path, m, with_can=False) as w:
        w.write_frame(c, d, 1, index=0)
        w.write_frame(c, d, 2, index=FRAMES_PER_CHUNK)
    assert (tmp_path / "frames/000000/000000_depth.png").exists()
    assert (tmp_path / "frames/000001/001000_depth.png").exists()
    assert [f.index for f in SessionReader(tmp_path).frames()] == [0, FRAMES_PER_CHUNK]


def test_refuses_to_overwrite(tmp_path):
    _write(tmp_path)
    with pytest.raises(SessionError, match="already holds a session"):
        SessionWriter(tmp_path, SessionManifest(camera=default_camera(W, H)))


def test_corrupt_frame_file_is_counted_and_skipped(tmp_path):
    _write(tmp_path, n=5)
    depth2 = tmp_path / "frames/000000/000002_depth.png"
    depth2.write_bytes(depth2.read_bytes()[:100])  # cut mid-file
    (tmp_path / "frames/000000/000003_color.png").unlink()
    r = SessionReader(tmp_path)
    assert [f.index for f in r.frames()] == [0, 1, 4]
    assert r.problems.counts["corrupt_frame"] == 2
    assert any("frame 2" in p and "depth" in p for p in r.problems.summary())


def test_truncated_jpeg_is_detected(tmp_path):
    _write(tmp_path, n=3, color_format="jpg")
    p = tmp_path / "frames/000000/000001_color.jpg"
    p.write_bytes(p.read_bytes()[:-200])
    r = SessionReader(tmp_path)
    assert [f.index for f in r.frames()] == [0, 2]
    assert r.problems.counts["corrupt_frame"] == 1


def test_truncated_index_keeps_the_rest(tmp_path):
    _write(tmp_path, n=5)
    idx = tmp_path / "frames.csv"
    text = idx.read_text()
    idx.write_text(text[: len(text) - 20])  # as if killed while writing the last row
    r = SessionReader(tmp_path)
    assert [f.index for f in r.frames()] == [0, 1, 2, 3]
    assert r.problems.counts["truncated_index"] == 1


def test_malformed_and_non_monotonic_rows(tmp_path):
    _write(tmp_path, n=5)
    idx = tmp_path / "frames.csv"
    lines = idx.read_text().splitlines(keepends=True)
    # row of frame 2 gets a timestamp before frame 1's; a garbage row is inserted
    parts = lines[3].split(",")
    parts[2] = str(int(parts[2]) - 100_000_000)
    lines[3] = ",".join(parts)
    lines.insert(2, "garbage,row\n")
    idx.write_text("".join(lines))
    r = SessionReader(tmp_path)
    assert [f.index for f in r.frames()] == [0, 1, 3, 4]
    assert r.problems.counts["non_monotonic_timestamp"] == 1
    assert r.problems.counts["malformed_index_row"] == 1
    assert any("not after" in p for p in r.problems.summary())


def test_bad_index_header_is_a_clear_error(tmp_path):
    _write(tmp_path, n=1)
    (tmp_path / "frames.csv").write_text("a,b\n")
    with pytest.raises(SessionError, match="header"):
        list(SessionReader(tmp_path).frames())


def test_atomic_write_leaves_old_content_on_failure(tmp_path):
    target = tmp_path / "derived" / "summary.json"
    atomic_write_json(target, {"v": 1})
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert target.read_text().strip().startswith("{")
    assert '"v": 1' in target.read_text()
    assert [p.name for p in target.parent.iterdir()] == ["summary.json"]
