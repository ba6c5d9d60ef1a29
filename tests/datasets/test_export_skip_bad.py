"""An export that cannot take a session says why from the session itself; --skip-bad
exports the rest and lists the ones left out; --append refuses a session from another rig,
naming the fields that differ."""

from __future__ import annotations

import json
import shutil

import pytest

from kerchief.capture.rig import Rig
from kerchief.cli import main
from kerchief.processing.process import process_session
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from session_copies import copy_session


@pytest.fixture(scope="module")
def sessions(small_twin_session, tmp_path_factory):
    """(a 1 s session, a 2-frame one with CAN traffic, the 1 s one on a rig with another
    spool), all processed."""
    root = tmp_path_factory.mktemp("skip-bad")
    good = copy_session(small_twin_session, root / "good")
    process_session(good, write_report=False, simulate=False)
    short = root / "short"
    cfg = TwinConfig(camera=TwinCamera(width=160, height=120))
    record_twin_session(short, "accel", duration_s=0.07, seed=0, config=cfg)
    process_session(short, write_report=False, simulate=False)
    other = root / "other"
    shutil.copytree(good, other)  # its metrics stay: export reads them, not the rig
    spool = Rig().wrist.spool_radius_m * 1.5
    Rig().with_overrides(**{"wrist.spool_radius_m": spool}).attach(other)
    return good, short, other


def _run(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip()


def test_a_short_session_is_refused_for_its_real_reason_and_skip_bad_exports_the_rest(
    sessions, tmp_path, capsys
):
    good, short, _ = sessions
    code, out, info_err = _run(capsys, "info", str(short), "--json")
    messages = json.loads(out)["can_messages"]
    assert messages > 0 and json.loads(out)["frames"] == 2
    code, _, err = _run(capsys, "export", "lerobot", str(good), str(short), "--out",
                        str(tmp_path / "ds"), "--json")  # fmt: skip
    assert code == 2 and "\n" not in err and not (tmp_path / "ds").exists()
    assert f"its {messages} CAN messages decode" in err and "too short" in err
    assert "record with CAN" not in err
    assert err.endswith("(--skip-bad leaves it out and exports the others)")  # the way on
    code, out, _ = _run(capsys, "export", "lerobot", str(good), str(short), "--out",
                        str(tmp_path / "ds"), "--json", "--skip-bad")  # fmt: skip
    assert code == 0
    summary = json.loads(out)
    assert [s["session"] for s in summary["sessions"]] == [str(good)]
    assert [s["session"] for s in summary["skipped"]] == [str(short)]
    assert "too short" in summary["skipped"][0]["reason"]
    assert summary["total_episodes"] == 1


def test_append_from_another_rig_is_refused_with_the_difference(sessions, tmp_path, capsys):
    good, _, other = sessions
    ds = tmp_path / "ds"
    assert _run(capsys, "export", "lerobot", str(good), "--out", str(ds), "--json")[0] == 0
    info_before = (ds / "meta/info.json").read_bytes()
    code, _, err = _run(capsys, "export", "lerobot", str(other), "--out", str(ds), "--append")
    assert code == 2 and "\n" not in err
    assert "another rig" in err and "wrist.spool_radius_m" in err
    assert "--skip-bad" not in err  # the only session given: nothing else to export
    assert (ds / "meta/info.json").read_bytes() == info_before  # nothing was added
    # the same rig appends; skip-bad with only the other rig's session leaves nothing to do
    assert _run(capsys, "export", "lerobot", str(good), "--out", str(ds), "--append")[0] == 0
    code, _, err = _run(capsys, "export", "lerobot", str(other), "--out", str(ds), "--append",
                        "--skip-bad")  # fmt: skip
    assert code == 2 and "no session can be exported" in err and "wrist.spool_radius_m" in err
