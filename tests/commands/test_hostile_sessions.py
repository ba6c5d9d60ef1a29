"""Property tests: damaged sessions through `info`, `process` and `export` keep the promise.

One tiny twin session (160x120, 1 s) is recorded and processed per test run. Each example
copies it, damages it (bytes flipped, rows cut, files removed, frames of the wrong size,
timestamps shuffled, paths leading out, hostile manifest values) and runs one command
in-process. The promise (README, docs/robustness.md): exit 0 with JSON on stdout (damaged
items counted), or exit 2 with exactly one line on stderr; never an exception escaping
``main``; and no file outside the session opened (checked with an audit hook on every
``open``, symlinks resolved). ``KERCHIEF_FUZZ_EXAMPLES`` scales the example counts;
``KERCHIEF_FUZZ_REPORT=FILE`` appends the tallies as JSON lines.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import tempfile
from collections import Counter
from pathlib import Path

import can
import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hostile_kit import run
from kerchief.capture.can_io import CanLogWriter
from kerchief.capture.can_log_read import read_blf
from kerchief.cli import main
from session_copies import copy_session

SCALE = float(os.environ.get("KERCHIEF_FUZZ_EXAMPLES", "1"))
TALLY: dict[str, Counter] = {}


@pytest.fixture(scope="session")
def base(small_twin_session, tmp_path_factory):
    """(processed tiny twin session, folder outside it holding files nothing may read)."""
    root = tmp_path_factory.mktemp("hostile")
    session = copy_session(small_twin_session, root / "base")
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert main(["process", str(session), "--no-report", "--json"]) == 0
    outside = root / "outside"
    outside.mkdir()
    secret = np.zeros((120, 160, 3), np.uint8)
    secret[..., 1] = 255  # pure green: what an export must never contain
    cv2.imwrite(str(outside / "secret.png"), secret)
    cv2.imwrite(str(outside / "secret_depth.png"), np.full((120, 160), 777, np.uint16))
    (outside / "secret.json").write_text((session / "session.json").read_text())
    return session, outside


# -- damages -----------------------------------------------------------------------------
SESSION_FILES = ["frames.csv", "session.json", "can.blf", "derived/metrics.parquet",
                 "frames/000000/000003_color.jpg", "frames/000000/000004_depth.png"]  # fmt: skip


def _rows(s: Path) -> list[str]:
    p = s / "frames.csv"
    if not p.is_file():
        return []
    return p.read_bytes().decode("utf-8", "replace").splitlines(keepends=True)


def _write_rows(s: Path, rows: list[str]) -> None:
    (s / "frames.csv").write_text("".join(rows))


def flip(s: Path, outside: Path, name: str, at: float, xor: int, n: int) -> None:
    p = s / name
    if not p.is_file():
        return
    raw = bytearray(p.read_bytes())
    if raw:
        k = int(at * (len(raw) - 1))
        for j in range(k, min(len(raw), k + n)):
            raw[j] ^= xor
        p.write_bytes(bytes(raw))


def cut(s: Path, outside: Path, name: str, at: float) -> None:
    p = s / name
    if p.is_file():
        raw = p.read_bytes()
        p.write_bytes(raw[: int(at * len(raw))])


def remove(s: Path, outside: Path, name: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        (s / name).unlink()


def wrong_size(s: Path, outside: Path, k: int, w: int, h: int) -> None:
    name = "color.jpg" if k % 2 else "depth.png"
    path = s / f"frames/000000/{k:06d}_{name}"
    if path.is_symlink() or not path.parent.is_dir():
        return
    img = np.zeros((h, w), np.uint16) if name.endswith("png") else np.zeros((h, w, 3), np.uint8)
    cv2.imwrite(str(path), img)


def shuffle_times(s: Path, outside: Path, seed: int) -> None:
    rows = _rows(s)
    body = [r.split(",") for r in rows[1:]]
    rng = np.random.default_rng(seed)
    hosts = [r[2] for r in body if len(r) == 5]
    rng.shuffle(hosts)
    for r, h in zip([r for r in body if len(r) == 5], hosts, strict=False):
        r[2] = h
    _write_rows(s, rows[:1] + [",".join(r) for r in body])


def shuffle_can(s: Path, outside: Path, seed: int) -> None:
    if not (s / "can.blf").is_file():
        return
    msgs = list(read_blf(s / "can.blf"))
    if not msgs:
        return
    rng = np.random.default_rng(seed)
    for _ in range(max(1, len(msgs) // 20)):
        i, j = rng.integers(0, len(msgs), 2)
        msgs[i], msgs[j] = msgs[j], msgs[i]
    (s / "can.blf").unlink()
    with CanLogWriter(s / "can.blf") as w:
        for m in msgs:
            w.write(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                is_extended_id=m.is_extended_id, data=m.data))  # fmt: skip


def escape(s: Path, outside: Path, k: int, how: str) -> None:
    rows = _rows(s)
    parts = rows[k + 1].split(",") if k + 1 < len(rows) else []
    if len(parts) != 5 and how not in ("manifest_link", "index_dev_zero"):
        return
    if how == "absolute":
        parts[3] = str(outside / "secret.png")
    elif how == "dotdot":
        parts[4] = "../outside/secret_depth.png\n"
    elif how == "file_link":
        link = s / parts[3]
        if not link.parent.is_dir():
            return
        link.unlink(missing_ok=True)
        link.symlink_to(outside / "secret.png")
    elif how == "dir_link":
        (s / "frames/evil").unlink(missing_ok=True)
        (s / "frames/evil").symlink_to(outside, target_is_directory=True)
        parts[3] = "frames/evil/secret.png"
    elif how == "manifest_link":
        (s / "session.json").unlink(missing_ok=True)
        (s / "session.json").symlink_to(outside / "secret.json")
    elif how == "index_dev_zero":
        (s / "frames.csv").unlink(missing_ok=True)
        (s / "frames.csv").symlink_to("/dev/zero")
        return
    if len(parts) == 5:
        _write_rows(s, rows[: k + 1] + [",".join(parts)] + rows[k + 2 :])


HOSTILE_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.text(max_size=8),
    st.none(),
    st.sampled_from([1e-300, 0, -1, 10**9, "DEEP"]),
)
MANIFEST_KEYS = [("camera", "fps"), ("camera", "color", "width"), ("camera", "color", "fx"),
                 ("camera", "depth_scale_m"), ("camera", "latency_ms"), ("schema_version",),
                 ("handkerchief", "unfolded_area_m2"), ("extra", "x")]  # fmt: skip


def manifest_value(s: Path, outside: Path, key: tuple, value) -> None:
    try:
        doc = json.loads((s / "session.json").read_text())
    except (OSError, ValueError, RecursionError):
        return  # an earlier damage already broke it
    node = doc
    for k in key[:-1]:
        if not isinstance(node, dict):
            return
        node = node.setdefault(k, {})
    if not isinstance(node, dict):
        return
    node[key[-1]] = "@@DEEP@@" if value == "DEEP" else value
    text = json.dumps(doc, allow_nan=True).replace('"@@DEEP@@"', "[" * 100_000 + "]" * 100_000)
    (s / "session.json").write_text(text)


DAMAGE = st.one_of(
    st.tuples(st.just(flip), st.sampled_from(SESSION_FILES), st.floats(0, 1),
              st.integers(1, 255), st.integers(1, 64)),
    st.tuples(st.just(cut), st.sampled_from(SESSION_FILES), st.floats(0, 1)),
    st.tuples(st.just(remove), st.sampled_from(SESSION_FILES)),
    st.tuples(st.just(wrong_size), st.integers(0, 29), st.integers(1, 400), st.integers(1, 300)),
    st.tuples(st.just(shuffle_times), st.integers(0, 2**16)),
    st.tuples(st.just(shuffle_can), st.integers(0, 2**16)),
    st.tuples(st.just(escape), st.integers(0, 29),
              st.sampled_from(["absolute", "dotdot", "file_link", "dir_link", "manifest_link",
                               "index_dev_zero"])),
    st.tuples(st.just(manifest_value), st.sampled_from(MANIFEST_KEYS), HOSTILE_VALUES),
)  # fmt: skip


# -- the promise --------------------------------------------------------------------------
COMMAND_TIMEOUT_S = 120


class CommandHung(Exception):
    pass


def _hung(signum, frame):
    raise CommandHung(f"a command ran over {COMMAND_TIMEOUT_S} s (an unbounded read?)")


def _run_damaged(base, damages, argv_for) -> tuple[int, str, str]:
    session, outside = base
    with tempfile.TemporaryDirectory(dir=session.parent) as work:
        s = Path(work) / "s"
        shutil.copytree(session, s, symlinks=True)
        for fn, *args in damages:
            fn(s, outside, *args)
        previous = signal.signal(signal.SIGALRM, _hung)
        signal.alarm(COMMAND_TIMEOUT_S)  # a read that never ends fails the test, not the suite
        try:
            code, out, err, opened = run(argv_for(s, Path(work)), outside)
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        assert not opened, f"read outside the session: {opened}"
        return code, out, err


def _check_promise(command: str, code: int, out: str, err: str, damages) -> None:
    tally = TALLY.setdefault(command, Counter())
    tally["tried"] += 1
    lines = err.strip().splitlines()
    if code == 0:
        data = json.loads(out)
        assert isinstance(data, dict)
        tally["exit 0"] += 1
        if data.get("problems"):
            tally["exit 0, problems counted"] += 1
    else:
        assert code == 2, (code, err, damages)
        assert len(lines) == 1 and lines[0].startswith("kerchief"), (err, damages)
        assert "Traceback" not in err
        tally["exit 2, one line"] += 1
    tally["handled"] += 1


def _n(k: int) -> int:
    return max(1, int(k * SCALE))


FUZZ = dict(
    deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                           HealthCheck.data_too_large],
)  # fmt: skip


@settings(max_examples=_n(40), **FUZZ)
@given(damages=st.lists(DAMAGE, min_size=1, max_size=3))
def test_info_keeps_the_promise(base, damages):
    code, out, err = _run_damaged(base, damages, lambda s, w: ["info", str(s), "--json"])
    _check_promise("info", code, out, err, damages)


@settings(max_examples=_n(20), **FUZZ)
@given(damages=st.lists(DAMAGE, min_size=1, max_size=2))
def test_process_keeps_the_promise(base, damages):
    code, out, err = _run_damaged(
        base, damages, lambda s, w: ["process", str(s), "--json", "--no-report"]
    )
    _check_promise("process", code, out, err, damages)


@settings(max_examples=_n(12), **FUZZ)
@given(damages=st.lists(DAMAGE, min_size=1, max_size=2))
def test_export_keeps_the_promise(base, damages):
    def argv(s: Path, work: Path) -> list[str]:
        return ["export", "lerobot", str(s), "--out", str(work / "ds"), "--json", "--codec", "h264"]

    code, out, err = _run_damaged(base, damages, argv)
    _check_promise("export", code, out, err, damages)


def test_zz_report_tallies():
    """Print (and with KERCHIEF_FUZZ_REPORT, append) what the fuzz tests tried."""
    for command, tally in sorted(TALLY.items()):
        assert tally["handled"] == tally["tried"]
        print(f"fuzz {command}: {dict(tally)}")
    report = os.environ.get("KERCHIEF_FUZZ_REPORT")
    if report:
        with open(report, "a", encoding="utf-8") as f:
            f.write(json.dumps({k: dict(v) for k, v in TALLY.items()}) + "\n")
