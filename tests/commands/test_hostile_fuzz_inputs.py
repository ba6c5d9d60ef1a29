"""Property tests (hypothesis, derandomized) for the inputs of issue 27: rig files,
calibration and sim-params JSON, image-folder lists and links inside a session.

Each example builds one hostile input and runs the command in-process. The promise
(docs/robustness.md): exit 0 with JSON (damage counted), or exit 2 with one line on
stderr; never a traceback; nothing outside the session or import folder opened (an audit
hook on ``open``; /dev/zero and /etc/passwd count as outside); and what a command wrote
opens again (an imported session passes ``info``). ``KERCHIEF_FUZZ_EXAMPLES`` scales the
example counts.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hostile_kit import image_folder, run
from session_copies import copy_session

SCALE = float(os.environ.get("KERCHIEF_FUZZ_EXAMPLES", "1"))
RIG_DATA = Path(__file__).parents[1] / "data" / "rig"
FUZZ = dict(
    deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                           HealthCheck.data_too_large],
)  # fmt: skip


def _n(k: int) -> int:
    return max(1, int(k * SCALE))


def _kept_promise(code: int, out: str, err: str, opened: list[str], what) -> dict | None:
    assert not opened, f"opened outside: {opened} ({what})"
    assert "Traceback" not in err, (err, what)
    if code == 0:
        data = json.loads(out)
        assert isinstance(data, dict)
        return data
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("kerchief"), (code, err, what)
    return None


@pytest.fixture(scope="module")
def place(tmp_path_factory):
    """(work root, outside folder with files nothing may read)."""
    root = tmp_path_factory.mktemp("fuzz-inputs")
    outside = root / "outside"
    outside.mkdir()
    shutil.copy(RIG_DATA / "other_wrist.dbc", outside / "secret.dbc")
    (outside / "secret.json").write_text('{"name": "secret"}')
    os.mkfifo(outside / "pipe")
    return root, outside


# hostile leaves and paths
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**70), 2**70),
    st.sampled_from([0, -1, 1e-300, 1e300, 2**63, True]),
)  # fmt: skip
TEXT = st.one_of(st.text(max_size=12), st.sampled_from(["\x1b[2J", "\\" * 50, "../../etc"]))


def _paths(outside: Path) -> st.SearchStrategy:
    return st.sampled_from([
        "/dev/zero", "/etc/passwd", str(outside / "secret.dbc"), str(outside / "pipe"),
        "../outside/secret.dbc", "missing.dbc", "", "wrist", str(outside),
    ])  # fmt: skip


JSON_VALUES = st.recursive(
    st.one_of(st.none(), NUMBERS, TEXT),
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(TEXT, kids, max_size=4)),
    max_leaves=12,
)
DEEP = st.sampled_from(["[" * 100_000 + "]" * 100_000, "{" * 2000 + "}" * 2000])


def _json_text(value) -> str:
    return json.dumps(value, allow_nan=True)


# -- rig files ---------------------------------------------------------------------------
RIG_KEYS = ["name", "camera.width", "camera.fps", "can.dbc", "can.bitrate", "wrist.d_m",
            "wrist.theta_deg", "handkerchief.unfolded_area_m2", "segmentation.prompt_box",
            "can.signals.motor_cmd_1.scale", "nonsense.key"]  # fmt: skip


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if abs(v) == float("inf"):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return json.dumps(str(v))  # a TOML basic string


@settings(max_examples=_n(30), **FUZZ)
@given(data=st.data())
def test_rig_check_keeps_the_promise(place, data):
    root, outside = place
    base = (RIG_DATA / "other_rig.toml").read_text()
    edits = data.draw(st.lists(st.tuples(st.sampled_from(RIG_KEYS),
                                         st.one_of(NUMBERS, TEXT, _paths(outside))),
                               max_size=3))  # fmt: skip
    deep = data.draw(st.sampled_from([None, "array", "table", "inline"]))
    with tempfile.TemporaryDirectory(dir=root) as work:
        folder = Path(work)
        shutil.copy(RIG_DATA / "other_wrist.dbc", folder / "other_wrist.dbc")
        text = base
        for key, value in edits:  # dotted keys at the top: later ones may clash (invalid TOML)
            text = f"{key} = {_toml_value(value)}\n" + text
        if deep == "array":
            text += "deep = " + "[" * 50_000 + "]" * 50_000 + "\n"
        elif deep == "table":
            text += "[" + ".".join(["t"] * 5_000) + "]\n"  # tomllib is slow on long headers
        elif deep == "inline":
            text += "deep = " + "{a = " * 1000 + "1" + "}" * 1000 + "\n"
        (folder / "rig.toml").write_text(text)
        result = run(["rig", "check", str(folder / "rig.toml"), "--json"], outside)
        _kept_promise(*result, (edits, deep))


# -- calibration and sim-params JSON ------------------------------------------------------
CALIBRATION = st.fixed_dictionaries(
    {}, optional={"fx": NUMBERS, "fy": NUMBERS, "cx": NUMBERS, "cy": NUMBERS,
                  "depth_scale_m": NUMBERS, "depth": JSON_VALUES,
                  "depth_to_color": st.one_of(JSON_VALUES, st.fixed_dictionaries(
                      {"rotation": st.lists(st.lists(NUMBERS, min_size=3, max_size=3),
                                            min_size=3, max_size=3),
                       "translation_m": st.lists(NUMBERS, min_size=3, max_size=3)}))},
)  # fmt: skip


@pytest.fixture(scope="module")
def folder(place):
    return image_folder(place[0] / "folder")


@settings(max_examples=_n(20), **FUZZ)
@given(cal=st.one_of(CALIBRATION, JSON_VALUES), deep=st.one_of(st.none(), DEEP))
def test_import_folder_calibration_keeps_the_promise(place, folder, cal, deep):
    root, outside = place
    with tempfile.TemporaryDirectory(dir=root) as work:
        path = Path(work) / "cal.json"
        text = _json_text(cal)
        if deep is not None:
            text = '{"depth": ' + deep + "}"
        path.write_text(text)
        out = Path(work) / "s"
        result = run(["import", "folder", str(folder), "--out", str(out), "--calibration",
                      str(path), "--json"], outside)  # fmt: skip
        if _kept_promise(*result, cal) is not None:  # what was written opens again
            code, _, err, _ = run(["info", str(out), "--json"])
            assert code == 0, err
        else:
            assert not out.exists()


@pytest.fixture(scope="module")
def session(small_twin_session, place):
    return copy_session(small_twin_session, place[0] / "session")


SIM_NAMES = st.sampled_from(["gamma_per_s", "k_compression_n_m", "dt_s", "nonsense", ""])


@settings(max_examples=_n(20), **FUZZ)
@given(
    doc=st.one_of(
        JSON_VALUES,
        st.fixed_dictionaries({"params": st.dictionaries(SIM_NAMES, st.one_of(
            NUMBERS, st.fixed_dictionaries({"value": NUMBERS})), max_size=3)}),
    ),
    deep=st.one_of(st.none(), DEEP),
)  # fmt: skip
def test_sim_params_keep_the_promise(place, session, doc, deep):
    root, outside = place
    with tempfile.TemporaryDirectory(dir=root) as work:
        path = Path(work) / "fit.json"
        path.write_text('{"params": ' + deep + "}" if deep is not None else _json_text(doc))
        s = copy_session(session, Path(work) / "s")
        result = run(["process", str(s), "--no-report", "--json", "--sim-params", str(path)],
                     outside)  # fmt: skip
        _kept_promise(*result, doc)


# -- image-folder lists -------------------------------------------------------------------
def _list_line(outside: Path) -> st.SearchStrategy:
    time = st.one_of(
        st.sampled_from(["100.0", "1e5", "-1", "99999999999999999999999", "100.033333", "nan", ""]),
        st.text(max_size=6),
    )
    name = st.one_of(
        st.sampled_from(
            [
                "/etc/passwd",
                "../../x.png",
                "/dev/zero",
                str(outside / "pipe"),
                "rgb",
                "rgb/missing.png",
                "link.png",
                "depth.txt",
            ]
        ),
        st.text(max_size=10),
    )
    return st.tuples(time, name).map(lambda tn: f"{tn[0]} {tn[1]}\n")  # fmt: skip


@settings(max_examples=_n(20), **FUZZ)
@given(data=st.data())
def test_import_folder_lists_keep_the_promise(place, folder, data):
    root, outside = place
    which = data.draw(st.sampled_from(["rgb.txt", "depth.txt"]))
    extra = data.draw(st.lists(_list_line(outside), max_size=4))
    at = data.draw(st.integers(0, 7))
    with tempfile.TemporaryDirectory(dir=root) as work:
        src = Path(work) / "src"
        shutil.copytree(folder, src)
        (src / "link.png").symlink_to(outside / "secret.dbc")
        lines = (src / which).read_text().splitlines(keepends=True)
        lines[at:at] = extra
        (src / which).write_text("".join(lines))
        out = Path(work) / "s"
        result = run(["import", "folder", str(src), "--out", str(out), "--json"], outside)
        if _kept_promise(*result, extra) is not None:
            code, _, err, _ = run(["info", str(out), "--json"])
            assert code == 0, err


# -- links inside a session ---------------------------------------------------------------
INSIDE = ["derived", "derived/summary.json", "derived/metrics.parquet", "rig", "rig/rig.json",
          "rig/wrist.dbc", "frames", "can.blf"]  # fmt: skip


@pytest.fixture(scope="module")
def processed(session, place):
    s = copy_session(session, place[0] / "processed")
    code, _, err, _ = run(["process", str(s), "--no-report", "--json"])
    assert code == 0, err
    from kerchief.capture.rig import Rig

    Rig.load(RIG_DATA / "other_rig.toml").store(s)
    return s


@settings(max_examples=_n(24), **FUZZ)
@given(
    links=st.lists(st.tuples(st.sampled_from(INSIDE),
                             st.sampled_from(["outside", "dev_zero", "fifo", "other"])),
                   min_size=1, max_size=2, unique_by=lambda t: t[0]),
    command=st.sampled_from(["info", "report", "export table", "import can"]),
)  # fmt: skip
def test_links_inside_a_session_keep_the_promise(place, processed, links, command):
    root, outside = place
    with tempfile.TemporaryDirectory(dir=root) as work:
        s = Path(work) / "s"
        shutil.copytree(processed, s, symlinks=True)
        other = Path(work) / "other"
        shutil.copytree(processed, other, symlinks=True)
        for rel, how in links:
            path = s / rel
            if not (path.exists() or path.is_symlink()):
                continue
            target = {"outside": outside / "secret.json", "dev_zero": Path("/dev/zero"),
                      "fifo": outside / "pipe", "other": other / rel}[how]  # fmt: skip
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
            path.symlink_to(target)
        argv = {
            "info": ["info", str(s), "--json"],
            "report": ["report", str(s), "--out", str(Path(work) / "r"), "--json"],
            "export table": ["export", "table", str(s), "--out", str(Path(work) / "t.parquet"),
                             "--no-process", "--json"],
            "import can": ["import", "can", str(s), str(RIG_DATA.parent / "can" / "logfile.asc"),
                           "--replace", "--json"],
        }[command]  # fmt: skip
        before = sorted(p.relative_to(other).as_posix() for p in other.rglob("*"))
        _kept_promise(*run(argv, outside, other), (links, command))
        assert sorted(p.relative_to(other).as_posix() for p in other.rglob("*")) == before
