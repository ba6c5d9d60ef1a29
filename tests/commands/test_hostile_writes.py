"""Issue 27, causes 4-8: a full disk is one line and keeps the previous output, imports are
atomic (a kill leaves nothing, a rerun equals an uninterrupted run), nothing good is
replaced without asking, resume sees changed inputs and a busy session, and a signal
finishes the live recording."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hostile_kit import exit_0_json, image_folder, one_line, run
from session_copies import copy_session

CAN_DATA = Path(__file__).parents[1] / "data" / "can"


@pytest.fixture(scope="module")
def processed(small_twin_session, tmp_path_factory):
    s = copy_session(small_twin_session, tmp_path_factory.mktemp("writes") / "processed")
    code, _, err, _ = run(["process", str(s), "--no-report", "--json"])
    assert code == 0, err
    return s


def _tree(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "session.json"
    }


def _frames(root: Path) -> list[str]:
    """The frame index without host times (an import takes the folder's own times)."""
    return (root / "frames.csv").read_text().splitlines()


# -- cause 4: a full disk -----------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (root only; skipped otherwise), as a full SD card or disk."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("a full-disk test mounts a small tmpfs, which needs root")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(disk: Path, leave_bytes: int) -> None:
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    (disk / "filler").write_bytes(b"\0" * max(0, free - leave_bytes))


def test_import_on_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, small_disk):
    src = image_folder(tmp_path / "src", n=30, w=64, h=48, noise=True)  # about 200 kB
    _fill(small_disk, 48 * 1024)
    code, _, err, _ = run(["import", "folder", str(src), "--out", str(small_disk / "s"), "-q"])
    assert "no space left" in one_line(code, err)
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]  # no session, no staging
    (small_disk / "filler").unlink()
    code, out, err, _ = run(
        ["import", "folder", str(src), "--out", str(small_disk / "s"), "--json"]
    )
    assert exit_0_json(code, out, err)["frames"] == 30  # the rerun works


def test_report_on_a_full_disk_keeps_the_previous_report(processed, tmp_path, small_disk):
    out = small_disk / "r"
    code, _, err, _ = run(["report", str(processed), "--out", str(out), "--json"])
    assert code == 0, err
    before = _tree(out)
    _fill(small_disk, 8 * 1024)
    code, _, err, _ = run(["report", str(processed), "--out", str(out), "--json"])
    assert "no space left" in one_line(code, err)
    assert _tree(out) == before  # page and tables: all the old ones, no temp file


# -- cause 5: imports are atomic ------------------------------------------------------------
def test_an_interrupted_import_leaves_no_session_and_reruns(tmp_path, monkeypatch):
    from kerchief.capture.session_writer import SessionWriter

    src = image_folder(tmp_path / "src", n=30)
    real = SessionWriter.add_frame

    def seventh_is_ctrl_c(self, frame):
        if self.frames_written == 7:
            raise KeyboardInterrupt
        return real(self, frame)

    monkeypatch.setattr(SessionWriter, "add_frame", seventh_is_ctrl_c)
    code, _, err, _ = run(["import", "folder", str(src), "--out", str(tmp_path / "s")])
    assert code == 130 and not (tmp_path / "s").exists()
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name]
    monkeypatch.setattr(SessionWriter, "add_frame", real)
    code, out, err, _ = run(["import", "folder", str(src), "--out", str(tmp_path / "s"), "--json"])
    assert exit_0_json(code, out, err)["frames"] == 30


def test_an_import_killed_mid_way_reruns_to_what_an_uninterrupted_one_writes(tmp_path):
    src = image_folder(tmp_path / "src", n=60, w=64, h=48)
    ref = tmp_path / "ref"
    assert run(["import", "folder", str(src), "--out", str(ref)])[0] == 0
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    cmd = [sys.executable, "-c", "import sys; from kerchief.cli import main; sys.exit(main())",
           "import", "folder", str(src), "--out", str(tmp_path / "s")]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    index = None
    while time.monotonic() < deadline and proc.poll() is None:
        found = list(tmp_path.glob(".s.*-staging/frames.csv"))
        if found and found[0].read_text().count("\n") > 5:
            index = found[0]
            break
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    if index is None:
        pytest.skip("the import ended before it could be killed mid-way")
    assert not (tmp_path / "s").exists()  # killed mid-way: no session that opens short
    code, out, err, _ = run(["import", "folder", str(src), "--out", str(tmp_path / "s"), "--json"])
    assert exit_0_json(code, out, err)["frames"] == 60
    assert not list(tmp_path.glob(".s.*-staging"))  # the dead run's staging is gone
    assert _frames(tmp_path / "s") == _frames(ref)
    assert _tree(tmp_path / "s") == _tree(ref)


# -- cause 6: nothing good replaced without asking -------------------------------------------
def test_import_can_refuses_a_session_that_has_a_log(processed, tmp_path):
    s = copy_session(processed, tmp_path / "s")
    before = (s / "can.blf").read_bytes()
    err = one_line(*run(["import", "can", str(s), str(CAN_DATA / "logfile.asc")])[:3:2])
    assert "already holds a CAN log" in err and "--replace" in err and "--append" in err
    assert (s / "can.blf").read_bytes() == before
    code, out, err, _ = run(["import", "can", str(s), str(CAN_DATA / "logfile.asc"), "--replace",
                             "--json"])  # fmt: skip
    data = exit_0_json(code, out, err)
    assert data["can_messages"] == 20 and data["replaced_existing_log"]


def test_import_can_append_merges_by_time_and_counts_duplicates(processed, tmp_path):
    from kerchief.capture.can_log_read import read_blf

    s = copy_session(processed, tmp_path / "s")
    own = list(read_blf(s / "can.blf"))
    (tmp_path / "same.blf").write_bytes((s / "can.blf").read_bytes())
    code, out, err, _ = run(["import", "can", str(s), str(tmp_path / "same.blf"), "--append",
                             "--json"])  # fmt: skip
    data = exit_0_json(code, out, err)
    assert data["duplicates"] == len(own) and data["can_messages_in_session"] == len(own)
    code, out, err, _ = run(["import", "can", str(s), str(CAN_DATA / "logfile.asc"), "--append",
                             "--json"])  # fmt: skip
    data = exit_0_json(code, out, err)
    merged = list(read_blf(s / "can.blf"))
    assert data["duplicates"] == 0 and len(merged) == len(own) + 20
    times = [m.timestamp for m in merged]
    assert times == sorted(times)
    one_line(*run(["import", "can", str(s), str(CAN_DATA / "logfile.asc"), "--append",
                   "--replace"])[:3:2])  # fmt: skip


def test_an_asc_cut_mid_line_is_counted_as_damage(tmp_path):
    from kerchief.capture.can_log_read import CanReadResult, iter_log

    text = (CAN_DATA / "logfile.asc").read_text()
    lines = text.splitlines(keepends=True)
    last_frame = max(i for i, ln in enumerate(lines) if " Rx " in ln or " Tx " in ln)
    cut = "".join(lines[:last_frame]) + lines[last_frame][:12]  # the last frame cut mid-line
    (tmp_path / "cut.asc").write_text(cut)
    result = CanReadResult()
    list(iter_log(tmp_path / "cut.asc", result))
    assert result.problems.counts["can_log_truncated"] == 1


def test_batch_never_overwrites_a_users_file_named_by_table(processed, tmp_path):
    mine = tmp_path / "results.csv"
    mine.write_text("my,own\n1,2\n")
    err = one_line(*run(["batch", str(processed), "--table", str(tmp_path / "results")])[:3:2])
    assert "not a kerchief batch table" in err and mine.read_text() == "my,own\n1,2\n"


# -- cause 7: resume sees what changed, and a busy session is not a failure -------------------
def test_resume_processes_a_session_whose_colour_image_changed_at_the_same_size(
    processed, tmp_path
):
    s = copy_session(processed, tmp_path / "s")
    table = str(tmp_path / "t")
    code, out, err, _ = run(["batch", str(s), "--table", table, "--json"])
    assert exit_0_json(code, out, err)["done"] == 1
    code, out, err, _ = run(["batch", str(s), "--table", table, "--resume", "--json"])
    assert exit_0_json(code, out, err)["skipped"] == 1
    image = sorted((s / "frames").rglob("*_color.jpg"))[3]
    raw = bytearray(image.read_bytes())
    raw[-3] ^= 0xFF  # same size, other content (in the entropy-coded data)
    image.write_bytes(bytes(raw))
    code, out, err, _ = run(["batch", str(s), "--table", table, "--resume", "--json"])
    assert exit_0_json(code, out, err)["done"] == 1


def test_a_session_another_run_is_processing_is_busy_not_failed(processed, tmp_path):
    s = copy_session(processed, tmp_path / "s")
    hold = ("import sys, time\nfrom kerchief.fileio.atomic import output_lock\n"
            "with output_lock(sys.argv[1], 'x'):\n    print('locked', flush=True)\n"
            "    time.sleep(60)\n")  # fmt: skip
    other = subprocess.Popen([sys.executable, "-c", hold, str(s / "derived")],
                             stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert other.stdout.readline().strip() == "locked"
        code, out, err, _ = run(["batch", str(s), "--table", str(tmp_path / "t"), "--json"])
        data = exit_0_json(code, out, err)
        assert data["busy"] == 1 and data["failed"] == []
    finally:
        other.kill()
        other.wait()


# -- cause 8: a signal finishes the live recording -------------------------------------------
def test_sigterm_during_live_replay_finishes_the_rrd_with_umask_permissions(processed, tmp_path):
    save = tmp_path / "live.rrd"
    me = os.getpid()

    def term_when_started() -> None:
        # once frames are in the recording (each 160x120 frame's raw depth alone is 38 kB),
        # however long a loaded machine takes to get there
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any(
            t.stat().st_size > 100_000 for t in tmp_path.glob(".live.rrd.*")
        ):
            time.sleep(0.02)
        os.kill(me, signal.SIGTERM)

    killer = threading.Thread(target=term_when_started, daemon=True)
    killer.start()
    code, out, err, _ = run(["live", "--replay", str(processed), "--save", str(save),
                             "--no-viewer", "--speed", "0.2", "--json"])  # fmt: skip
    killer.join()
    data = exit_0_json(code, out, err)
    assert data["interrupted"] and data["saved"] == str(save)
    umask = os.umask(0)
    os.umask(umask)
    assert save.stat().st_mode & 0o777 == 0o666 & ~umask
    assert not list(tmp_path.glob(".live.rrd.*"))  # no hidden temp file left
    from kerchief.sinks.rerun_session import read_rrd

    assert read_rrd(save)  # complete: a reader opens it
