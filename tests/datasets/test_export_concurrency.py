"""Two writers to one LeRobot output: the second is refused (a lock), a live export's staging
folder is never removed by another, and an output that would swallow its inputs is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from kerchief.cli import main
from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.lerobot_export import export_lerobot
from kerchief.errors import ConfigError

HOLD = (
    "import sys, time\n"
    "from kerchief.fileio.atomic import output_lock\n"
    "with output_lock(sys.argv[1], 'dataset'):\n"
    "    print('locked', flush=True)\n"
    "    time.sleep(60)\n"
)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return write_demo_session(tmp_path_factory.mktemp("s") / "a", n_frames=6, seed=0)


@pytest.fixture
def other_export(tmp_path):
    """Another process holding the output lock of tmp_path/ds, as a running export does."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path / "ds")], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    yield proc
    proc.kill()
    proc.wait()


def test_a_second_export_to_the_same_output_is_refused(session, tmp_path, other_export, capsys):
    staging = tmp_path / f".ds.{other_export.pid}-staging"
    (staging / "data").mkdir(parents=True)  # the first export's work in progress
    code = main(["export", "lerobot", str(session), "--out", str(tmp_path / "ds")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert f"another kerchief process (pid {other_export.pid}) is writing this dataset" in err
    assert staging.is_dir() and not (tmp_path / "ds").exists()
    # a typo in the second command does not get it past the lock either
    code = main(["export", "lerobot", str(tmp_path / "nope"), "--out", str(tmp_path / "ds")])
    assert code == 2 and staging.is_dir()


def test_a_live_exports_staging_is_kept_a_dead_ones_removed(session, tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        live_staging = tmp_path / f".ds.{sleeper.pid}-staging"
        dead_staging = tmp_path / f".ds.{dead.pid}-staging"
        live_staging.mkdir()
        dead_staging.mkdir()
        summary = export_lerobot([session], tmp_path / "ds")
        assert summary["total_episodes"] == 1
        assert live_staging.is_dir() and not dead_staging.exists()
        info = json.loads((tmp_path / "ds/meta/info.json").read_text())
        assert info["total_episodes"] == 1
    finally:
        sleeper.kill()
        sleeper.wait()


def test_outputs_that_hold_the_inputs_or_the_current_folder_are_refused(
    session, tmp_path, monkeypatch, capsys
):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    for out, why in [(".", "must name a dataset folder"), ("..", "must name a dataset folder"),
                     (str(tmp_path), "the current folder or holds it"),
                     (str(session.parent), "holds the session")]:  # fmt: skip
        code = main(["export", "lerobot", str(session), "--out", out])
        err = capsys.readouterr().err.strip()
        assert code == 2 and why in err and "\n" not in err, (out, err)
    assert sorted(os.listdir(work)) == [] and session.is_dir()
    with pytest.raises(ConfigError, match="must name a dataset folder"):
        export_lerobot([session], ".")


def test_an_out_name_with_glob_characters_removes_only_its_own_staging(session, tmp_path):
    """``--out 'e/run[1]'`` once removed ``e/.run1.*-staging-*``: the name was a pattern."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    other = tmp_path / f".run1.{dead.pid}-staging"  # another dataset's leftover
    own = tmp_path / f".run[1].{dead.pid}-staging"
    other.mkdir()
    own.mkdir()
    export_lerobot([session], tmp_path / "run[1]")
    assert other.is_dir() and not own.exists()
    assert (tmp_path / "run[1]" / "meta" / "info.json").is_file()
