"""A damaged or hostile session folder: each bad row or frame is skipped, counted and named,
nothing outside the folder is read, and no small file can hang a read or exhaust memory."""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from pathlib import Path

import can
import cv2
import numpy as np
import pytest
from PIL import Image

from kerchief.capture.can_io import CanLogWriter
from kerchief.capture.manifest import SessionManifest, default_camera, read_manifest
from kerchief.capture.session_reader import SessionReader
from kerchief.capture.session_writer import INDEX_NAME, SessionWriter
from kerchief.control.protocol import WristProtocol
from kerchief.control.wrist_log import decode_wrist_log
from kerchief.errors import ConfigError, SessionError
from kerchief.fileio.safe_io import image_size

W, H, N = 32, 24, 8


def _session(root: Path, n: int = N) -> Path:
    m = SessionManifest(camera=default_camera(W, H, color_format="png"))
    rng = np.random.default_rng(0)
    with SessionWriter(root, m, with_can=False) as w:
        for i in range(n):
            c = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            d = np.full((H, W), 1000 + i, np.uint16)
            w.write_frame(c, d, 1_000_000_000 + i * 33_000_000)
    return root


def _rows(root: Path) -> list[str]:
    return (root / INDEX_NAME).read_text().splitlines(keepends=True)


def _set_row(root: Path, k: int, row: str) -> None:
    rows = _rows(root)
    rows[k + 1] = row  # +1: the header
    (root / INDEX_NAME).write_text("".join(rows))


def _read(root: Path) -> tuple[list[int], SessionReader]:
    r = SessionReader(root)
    return [f.index for f in r.frames()], r


def test_paths_leading_out_of_the_session_are_refused(tmp_path):
    root = _session(tmp_path / "s")
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = outside / "secret.png"
    cv2.imwrite(str(secret), np.zeros((H, W, 3), np.uint8))
    rows = _rows(root)
    rows[2] = rows[2].replace("frames/000000/000001_color.png", str(secret))  # absolute
    rows[3] = rows[3].replace("frames/000000/000002_color.png", "../outside/secret.png")
    (root / INDEX_NAME).write_text("".join(rows))
    link = root / "frames/000000/000003_color.png"
    link.unlink()
    link.symlink_to(secret)  # a file link out of the folder
    (root / "frames/evil").symlink_to(outside, target_is_directory=True)  # a folder link
    rows = _rows(root)
    rows[5] = rows[5].replace("frames/000000/000004_color.png", "frames/evil/secret.png")
    (root / INDEX_NAME).write_text("".join(rows))
    got, r = _read(root)
    assert got == [0, 5, 6, 7]
    assert r.problems.counts["path_outside_session"] == 4
    text = " ".join(r.problems.messages)
    assert "absolute path" in text and "'..'" in text and "link to outside" in text
    assert "folder linked to outside" in text
    # a link that stays inside the session is fine
    inside = root / "frames/000000/000005_color.png"
    copy = root / "frames/copy.png"
    copy.write_bytes(inside.read_bytes())
    inside.unlink()
    inside.symlink_to(copy)
    assert 5 in _read(root)[0]


def test_one_bad_byte_or_huge_timestamp_costs_one_row(tmp_path):
    root = _session(tmp_path / "s")
    row = _rows(root)[4].split(",")
    row[2] = str(2**63)  # frame 3: host_t_ns over int64
    _set_row(root, 3, ",".join(row))
    raw = (root / INDEX_NAME).read_bytes().split(b"\n")
    raw[2] = raw[2].replace(b"frames", b"fr\xffmes", 1)  # frame 1: not UTF-8
    (root / INDEX_NAME).write_bytes(b"\n".join(raw))
    got, r = _read(root)
    assert got == [0, 2, 4, 5, 6, 7]
    assert r.problems.counts["malformed_index_row"] == 2
    assert "not UTF-8" in " ".join(r.problems.messages)
    index, _, host = r.timestamps()  # int64 arrays, no OverflowError
    assert list(index) == got and host.dtype == np.int64


def test_a_frame_of_another_size_is_skipped_and_named(tmp_path):
    root = _session(tmp_path / "s")
    big = np.zeros((H * 2, W * 2, 3), np.uint8)
    cv2.imwrite(str(root / "frames/000000/000002_color.png"), big)
    small_depth = np.zeros((H // 2, W // 2), np.uint16)
    cv2.imwrite(str(root / "frames/000000/000004_depth.png"), small_depth)
    got, r = _read(root)
    assert got == [0, 1, 3, 5, 6, 7]
    assert r.problems.counts["wrong_frame_size"] == 2
    assert f"is {2 * W}x{2 * H}, the manifest says {W}x{H}" in " ".join(r.problems.messages)


def _png_header_only(width: int, height: int) -> bytes:
    """A complete-looking PNG (signature, IHDR, a little IDAT, IEND) declaring a size."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * (1 + 3 * width) * 4)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_a_huge_declared_image_is_never_decoded(tmp_path):
    root = _session(tmp_path / "s")
    (root / "frames/000000/000001_color.png").write_bytes(_png_header_only(30000, 30000))
    got, r = _read(root)
    assert 1 not in got and len(got) == N - 1
    assert "is 30000x30000, the manifest says" in " ".join(r.problems.messages)


@pytest.mark.parametrize("w, h", [(1, 1), (37, 5), (640, 480), (1921, 1081)])
def test_image_size_from_headers_matches_the_decoders(w, h):
    rng = np.random.default_rng(w)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    for ext in (".png", ".jpg"):
        ok, buf = cv2.imencode(ext, img)
        assert ok and image_size(buf.tobytes()) == (w, h)
    for kw in ({"progressive": True}, {"quality": 50, "optimize": True}):
        out = io.BytesIO()
        Image.fromarray(img).save(out, "JPEG", **kw)
        assert image_size(out.getvalue()) == (w, h)
    assert image_size(b"GIF89a" + bytes(20)) is None


@pytest.mark.parametrize("name", ["session.json", INDEX_NAME])
def test_special_files_and_links_out_are_refused_without_reading(tmp_path, name):
    root = _session(tmp_path / "s")
    (root / name).unlink()
    (root / name).symlink_to("/dev/zero")
    with pytest.raises(SessionError, match="refused"):
        SessionReader(root)
    (root / name).unlink()
    os.mkfifo(root / name)  # inside the folder, but opening it would block forever
    with pytest.raises(SessionError, match="not a regular file"):
        SessionReader(root)


def test_a_fifo_as_a_frame_file_costs_that_frame(tmp_path):
    root = _session(tmp_path / "s")
    (root / "frames/000000/000003_depth.png").unlink()
    os.mkfifo(root / "frames/000000/000003_depth.png")
    got, r = _read(root)
    assert got == [0, 1, 2, 4, 5, 6, 7]
    assert "not a regular file" in " ".join(r.problems.messages)


def _manifest_dict(root: Path) -> dict:
    return json.loads((root / "session.json").read_text())


def test_hostile_manifests_are_one_line_errors(tmp_path):
    root = _session(tmp_path / "s")
    m = _manifest_dict(root)
    m["camera"]["fps"] = 1e-300
    (root / "session.json").write_text(json.dumps(m))
    with pytest.raises(ConfigError, match="camera.fps") as err:
        read_manifest(root)
    assert "\n" not in str(err.value)
    m["camera"]["fps"] = 30.0
    m["camera"]["color"]["width"] = 10**9
    (root / "session.json").write_text(json.dumps(m))
    with pytest.raises(ConfigError, match="camera.color.width"):
        read_manifest(root)
    deep = '{"a": ' + "[" * 100_000 + "]" * 100_000 + "}"
    text = json.dumps({**_manifest_dict(root), "extra": {}})
    (root / "session.json").write_text(text.replace('"extra": {}', '"extra": ' + deep))
    with pytest.raises(ConfigError, match="nested deeper") as err:
        read_manifest(root)
    assert "\n" not in str(err.value)
    (root / "session.json").write_bytes(b"{" + b" " * (2 << 20) + b"}")
    with pytest.raises(SessionError, match="exceeds"):
        read_manifest(root)


def test_can_timestamps_going_backwards_are_sorted_and_reported(tmp_path):
    root = _session(tmp_path / "s")
    proto = WristProtocol()
    t0 = 1.7e9  # BLF stores a calendar start time: use a real epoch
    msgs = []
    for i in range(40):
        t = t0 + 0.005 * i
        msgs.append(proto.encode({"cmd_alpha": 0.01 * i, "cmd_beta": 0.2}, t))
        msgs.append(proto.encode({"joint_1": 0.02 * i, "joint_2": -0.1}, t + 0.001))
    shuffled = list(msgs)
    shuffled[10], shuffled[30] = shuffled[30], shuffled[10]
    shuffled[51], shuffled[52] = shuffled[52], shuffled[51]
    with CanLogWriter(root / "can.blf") as w:
        for m in shuffled:
            w.write(can.Message(**{k: getattr(m, k) for k in ("timestamp", "arbitration_id",
                                                               "is_extended_id", "data")}))  # fmt: skip
    r = SessionReader(root)
    log = decode_wrist_log(r.can_messages(), protocol=proto)
    steps_back = int(np.sum(np.diff([m.timestamp for m in shuffled]) < 0))
    assert steps_back == 3  # 30 before 11, 10 after 29, 52 before 51
    assert r.problems.counts["can_time_backwards"] == steps_back == log.reordered
    truth = decode_wrist_log(msgs, protocol=proto)
    for name, col in truth.columns.items():
        np.testing.assert_allclose(log.columns[name], col, atol=1e-6, err_msg=name)
    assert np.all(np.diff(log.reference["t_ns"]) > 0)


def test_a_writer_never_takes_over_a_folder_that_is_not_a_session(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    m = SessionManifest(camera=default_camera(W, H))
    with pytest.raises(SessionError, match="not empty and not a session folder"):
        SessionWriter(user, m)
    with pytest.raises(SessionError, match="not empty and not a session folder"):
        SessionWriter(user, m, overwrite=True)
    assert [p.name for p in user.iterdir()] == ["thesis.tex"]
    assert (user / "thesis.tex").read_text() == "precious"
    with pytest.raises(SessionError, match="is not a folder"):
        SessionWriter("/dev/null", m)
    (tmp_path / "empty").mkdir()
    SessionWriter(tmp_path / "empty", m, with_can=False).close()  # an empty folder is fine
    assert (tmp_path / "empty" / "session.json").exists()


def test_a_can_log_linked_out_of_the_session_is_not_read(tmp_path):
    root = _session(tmp_path / "s")
    outside = tmp_path / "other.blf"
    with CanLogWriter(outside) as w:
        w.write(can.Message(timestamp=1.7e9, arbitration_id=0x10, data=b"\1"))
    (root / "can.blf").symlink_to(outside)
    r = SessionReader(root)
    assert list(r.can_messages()) == []
    assert r.problems.counts["path_outside_session"] == 1
