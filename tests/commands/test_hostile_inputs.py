"""Issue 27, causes 1-3 and the crash list: every file kerchief opens is confined to its
session or import folder and bounded, nested input is refused at parse time, and what is
written passes the reader's own rules. Each case as a user meets it, in-process, with an
audit hook proving nothing outside was opened."""

from __future__ import annotations

import json
import os
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from hostile_kit import exit_0_json, image_folder, one_line, run
from session_copies import copy_session

RIG_DATA = Path(__file__).parents[1] / "data" / "rig"


@pytest.fixture(scope="module")
def twin(small_twin_session, tmp_path_factory):
    return copy_session(small_twin_session, tmp_path_factory.mktemp("inputs") / "twin")


@pytest.fixture
def outside(tmp_path) -> Path:
    """A folder beside the session whose files nothing may open."""
    o = tmp_path / "outside"
    o.mkdir()
    return o


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _own_rig(folder: Path, dbc: str) -> Path:
    text = (RIG_DATA / "other_rig.toml").read_text().replace('"other_wrist.dbc"', f'"{dbc}"')
    (folder / "rig.toml").write_text(text)
    return folder / "rig.toml"


# -- cause 2: one bounded opener for every user-named file ---------------------------------
@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "folder"])
def test_a_rig_dbc_that_is_no_regular_file_is_one_line(tmp_path, kind):
    target = {"dev_zero": Path("/dev/zero"), "fifo": _fifo(tmp_path / "pipe.dbc"),
              "folder": tmp_path}[kind]  # fmt: skip
    rig = _own_rig(tmp_path, str(target))
    err = one_line(*run(["rig", "check", str(rig)])[:3:2])
    assert "DBC file" in err and "not a regular file" in err


def test_a_rig_dbc_without_extension_is_read_as_dbc(tmp_path):
    shutil.copy(RIG_DATA / "other_wrist.dbc", tmp_path / "wristdbc")
    code, out, err, _ = run(["rig", "check", str(_own_rig(tmp_path, "wristdbc")), "--json"])
    assert exit_0_json(code, out, err)["name"] == "test rig with its own protocol"


@pytest.mark.parametrize("option", ["--calibration", "--sim-params"])
def test_calibration_and_sim_params_that_are_fifos_or_dev_zero_are_one_line(twin, tmp_path, option):
    src = image_folder(tmp_path / "src")
    for bad in (Path("/dev/zero"), _fifo(tmp_path / "pipe.json")):
        if option == "--calibration":
            argv = ["import", "folder", str(src), "--out", str(tmp_path / "s"), option, str(bad)]
        else:
            argv = ["process", str(twin), "--no-report", option, str(bad)]
        code, _, err, opened = run(argv)
        assert "not a regular file" in one_line(code, err)
        assert not opened
    assert not (twin / "derived" / "summary.json").exists()


def test_image_lists_that_are_fifos_are_refused(tmp_path):
    src = image_folder(tmp_path / "src")
    (src / "rgb.txt").unlink()
    _fifo(src / "rgb.txt")
    err = one_line(*run(["import", "folder", str(src), "--out", str(tmp_path / "s")])[:3:2])
    assert "image list" in err and "not a regular file" in err
    assert not (tmp_path / "s").exists()


# -- cause 1: confinement of everything inside a session or import folder -----------------
@pytest.mark.parametrize("entry", ["/etc/passwd", "../../x.png", "{outside}/secret.png"])
def test_image_list_entries_leading_out_are_skipped_before_any_read(tmp_path, outside, entry):
    src = image_folder(tmp_path / "src")
    shutil.copy(src / "rgb" / os.listdir(src / "rgb")[0], outside / "secret.png")
    lines = (src / "rgb.txt").read_text().splitlines(keepends=True)
    t = lines[1].split()[0]
    lines[1] = f"{t} {entry.format(outside=outside)}\n"  # the first frame names a file outside
    (src / "rgb.txt").write_text("".join(lines))
    code, out, err, opened = run(
        ["import", "folder", str(src), "--out", str(tmp_path / "s"), "--json"], outside
    )
    data = exit_0_json(code, out, err)
    assert data["frames"] == 5 and any("path_outside" in p for p in data["problems"])
    assert not opened, opened


def _link_out(session: Path, rel: str, target: Path) -> None:
    path = session / rel
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(target, target_is_directory=target.is_dir())


def test_derived_linked_to_another_session_is_neither_read_nor_written(twin, tmp_path):
    other = copy_session(twin, tmp_path / "other")
    (other / "derived" / "summary.json").write_text('{"inputs_hash": "theirs"}')
    before = sorted(p.name for p in (other / "derived").iterdir())
    s = copy_session(twin, tmp_path / "s")
    _link_out(s, "derived", other / "derived")
    code, _, err, opened = run(["report", str(s), "--out", str(tmp_path / "r")], other)
    assert "derived" in one_line(code, err) and not opened
    code, _, err, opened = run(["process", str(s), "--no-report"], other)
    assert "derived" in one_line(code, err) and not opened
    assert sorted(p.name for p in (other / "derived").iterdir()) == before


@pytest.mark.parametrize("rel", ["derived/summary.json", "derived/metrics.parquet"])
def test_derived_files_linked_out_are_not_read_by_report(twin, tmp_path, outside, rel):
    s = copy_session(twin, tmp_path / "s")
    (s / "derived" / "summary.json").write_text("{}")
    (s / "derived" / "metrics.parquet").write_bytes(b"PAR1")
    (outside / Path(rel).name).write_bytes((s / rel).read_bytes())
    _link_out(s, rel, outside / Path(rel).name)
    code, _, err, opened = run(["report", str(s), "--out", str(tmp_path / "r")], outside)
    assert "outside the session" in one_line(code, err) and not opened


@pytest.mark.parametrize("rel", ["rig", "rig/rig.json", "rig/wrist.dbc"])
def test_a_stored_rig_linked_out_is_not_opened_by_info(twin, tmp_path, outside, rel):
    s = copy_session(twin, tmp_path / "s")
    from kerchief.capture.rig import Rig

    Rig.load(RIG_DATA / "other_rig.toml").store(
        s
    )  # rig/rig.json and rig/wrist.dbc, as record --rig stores them
    target = outside / Path(rel).name
    src = s / rel
    shutil.copytree(src, target) if src.is_dir() else shutil.copy(src, target)
    _link_out(s, rel, target)
    code, out, err, opened = run(["info", str(s), "--json"], outside)
    assert not opened, opened
    if code == 0:
        assert any("outside the session" in p for p in json.loads(out)["problems"])
    else:
        assert "outside the session" in one_line(code, err)


# -- cause 3: nesting and size at parse time; what is written passes the reader -------------
DEEP = 100_000


@pytest.mark.parametrize(
    "text",
    [f"name = {'[' * DEEP}{']' * DEEP}\n", "[" + ".".join(["a"] * 20_000) + "]\n",
     "x = " + "{a = " * 2000 + "1" + "}" * 2000 + "\n"],
    ids=["arrays", "tables", "inline"],
)  # fmt: skip
def test_deep_rig_toml_is_one_line(tmp_path, text):
    (tmp_path / "rig.toml").write_text(text)
    err = one_line(*run(["rig", "check", str(tmp_path / "rig.toml")])[:3:2])
    assert "rig file" in err


def test_a_deep_stored_rig_json_is_one_line_or_a_problem(twin, tmp_path):
    s = copy_session(twin, tmp_path / "s")
    (s / "rig").mkdir()
    (s / "rig" / "rig.json").write_text('{"name": ' + "[" * DEEP + "]" * DEEP + "}")
    for argv in (["info", str(s), "--json"], ["process", str(s), "--json", "--no-report"]):
        code, out, err, _ = run(argv)
        if code == 0:
            assert any("nests deeper" in p for p in json.loads(out)["problems"])
        else:
            assert "nests deeper" in one_line(code, err)


@pytest.mark.parametrize("option", ["--calibration", "--sim-params"])
def test_deep_json_options_are_one_line(twin, tmp_path, option):
    deep = tmp_path / "deep.json"
    deep.write_text('{"params": ' + "[" * DEEP + "]" * DEEP + "}")
    src = image_folder(tmp_path / "src")
    argv = (["import", "folder", str(src), "--out", str(tmp_path / "s"), option, str(deep)]
            if option == "--calibration" else ["process", str(twin), option, str(deep)])  # fmt: skip
    err = one_line(*run(argv)[:3:2])
    assert "nests deeper" in err


def test_a_rig_name_too_long_for_a_session_is_refused_before_recording(tmp_path):
    (tmp_path / "rig.toml").write_text("name = '" + "\\" * 600_000 + "'\n")
    err = one_line(*run(["rig", "check", str(tmp_path / "rig.toml")])[:3:2])
    assert "manifest" in err
    argv = ["record", "--rig", str(tmp_path / "rig.toml"), "--duration-s", "1", "--quiet",
            "--out", str(tmp_path / "s")]  # fmt: skip
    one_line(*run(argv)[:3:2])
    assert not (tmp_path / "s").exists()


def test_a_nan_in_a_calibration_is_refused_not_stored_as_null(tmp_path):
    cal = {"fx": 30.0, "fy": 30.0, "cx": 16.0, "cy": 12.0, "depth": {"fx": 30.0, "fy": 30.0,
           "cx": 16.0, "cy": 12.0}, "depth_to_color": {"rotation": [[1, 0, 0], [0, float("nan"),
           0], [0, 0, 1]], "translation_m": [0, 0, 0]}}  # fmt: skip
    (tmp_path / "cal.json").write_text(json.dumps(cal))  # json writes NaN as NaN
    src = image_folder(tmp_path / "src")
    argv = ["import", "folder", str(src), "--out", str(tmp_path / "s"), "--calibration",
            str(tmp_path / "cal.json")]  # fmt: skip
    assert "NaN" in one_line(*run(argv)[:3:2])
    assert not (tmp_path / "s").exists()


def test_the_manifest_writer_applies_the_readers_limit(tmp_path):
    from kerchief.capture.manifest import SessionManifest, default_camera, write_manifest
    from kerchief.errors import ConfigError

    manifest = SessionManifest(camera=default_camera(), extra={"note": "\\" * 600_000})
    with pytest.raises(ConfigError, match="more than the 1048576 a reader accepts"):
        write_manifest(tmp_path, manifest)
    assert not (tmp_path / "session.json").exists()


# -- cause 9: the crash list ---------------------------------------------------------------
def _png_header_only(path: Path, w: int, h: int) -> Path:
    """A PNG whose header declares ``w`` x ``h`` (one tiny compressed row follows)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))  # fmt: skip
    return path


def test_area_of_a_40000_square_mask_is_one_line(tmp_path):
    mask = _png_header_only(tmp_path / "m.png", 40_000, 40_000)
    err = one_line(*run(["area", "--mask", str(mask), "--depth", str(mask), "--fx", "1",
                         "--fy", "1"])[:3:2])  # fmt: skip
    assert "40000x40000" in err


@pytest.mark.parametrize(
    "extra", [["--seed", "-1"], ["--ensemble", "1000000000"], ["--bootstrap", "1000000000"]]
)
def test_sim_fit_numbers_are_checked_while_parsing(tmp_path, extra):
    argv = ["sim", "fit", str(tmp_path), "--fit-param", "gamma_per_s", "--out", str(tmp_path / "f")]
    one_line(*run([*argv, *extra])[:3:2])


@pytest.mark.parametrize("command", ["sim fit", "report"])
def test_an_out_that_is_a_file_is_refused_before_any_work(tmp_path, twin, command):
    (tmp_path / "taken").write_text("mine")
    argv = command.split() + [str(twin), "--out", str(tmp_path / "taken")]
    if command == "sim fit":
        argv += ["--fit-param", "gamma_per_s"]
    assert "is a file" in one_line(*run(argv)[:3:2])
    assert (tmp_path / "taken").read_text() == "mine"


def test_a_depth_time_beyond_int64_is_a_counted_line(tmp_path):
    src = image_folder(tmp_path / "src")
    lines = (src / "depth.txt").read_text().splitlines(keepends=True)
    lines.insert(2, "99999999999999999999999 depth/x.png\n")
    (src / "depth.txt").write_text("".join(lines))
    code, out, err, _ = run(["import", "folder", str(src), "--out", str(tmp_path / "s"), "--json"])
    data = exit_0_json(code, out, err)
    assert data["frames"] == 6 and any("beyond int64" in p for p in data["problems"])


def test_8_bit_depth_images_are_refused_with_the_reason(tmp_path):
    src = image_folder(tmp_path / "src", depth_bits=8)
    err = one_line(*run(["import", "folder", str(src), "--out", str(tmp_path / "s")])[:3:2])
    assert "16-bit" in err
    assert not (tmp_path / "s").exists()


def test_a_can_log_that_cannot_be_read_is_a_counted_problem(twin, tmp_path):
    s = copy_session(twin, tmp_path / "s")
    (s / "can.blf").unlink()
    (s / "can.blf").mkdir()  # what no read permission is for root: an OSError on open
    code, out, err, _ = run(["info", str(s), "--json"])
    data = exit_0_json(code, out, err)
    assert data["frames"] > 0 and any("can_log_unreadable" in p for p in data["problems"])


def test_escape_sequences_in_names_are_printed_escaped(tmp_path):
    evil = tmp_path / "x\x1b[2J\x1b]0;owned\x07"
    err = one_line(*run(["info", str(evil)])[:3:2])
    assert "\x1b" not in err and "\x07" not in err and "\\x1b" in err


def test_live_serve_on_a_busy_port_is_one_line(twin, tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        argv = ["live", "--replay", str(twin), "--serve", "--grpc-port", str(port),
                "--no-viewer", "--speed", "0"]  # fmt: skip
        assert "Address already in use" in one_line(*run(argv)[:3:2])


def test_a_recording_that_crashes_the_library_is_one_line(tmp_path, monkeypatch):
    """The child-process probe: a library crash (here a real SIGSEGV the child raises in
    itself, as librealsense does on a forged chunk size) is a one-line error."""
    from kerchief.errors import DataError
    from kerchief.sources import realsense_probe as realsense

    bag = tmp_path / "x.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n" + bytes(np.random.default_rng(0).integers(0, 256, 256)))
    crash = "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"
    real_run = realsense.subprocess.run
    monkeypatch.setattr(
        realsense.subprocess, "run", lambda argv, **kw: real_run([argv[0], "-c", crash], **kw)
    )
    with pytest.raises(DataError, match="librealsense crashed reading this recording.*SIGSEGV"):
        realsense.probe_recording(bag)
