"""Atomic writes give ordinary permissions and leave no temp behind; stale temps of dead
writers are removed (a live writer's are not); an output lock refuses a second writer."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys

import pytest

from kerchief.errors import ConfigError
from kerchief.fileio.atomic import (
    atomic_path,
    atomic_write_json,
    lock_path,
    output_lock,
    remove_stale_temps,
)


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_atomic_files_get_the_umask_mode_not_0600(tmp_path, umask):
    old = os.umask(umask)
    try:
        atomic_write_json(tmp_path / "a.json", {"x": 1})
        with open(tmp_path / "plain", "w") as f:  # what any new file gets
            f.write("x")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "a.json").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "plain").stat().st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "plain"]


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    atomic_write_json(tmp_path / "a.json", {"v": 1})
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "a.json") as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    assert (tmp_path / "a.json").read_text().strip().endswith("}")
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temps_of_dead_writers_are_removed_live_ones_kept(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "derived" / "masks").mkdir(parents=True)
        dead = tmp_path / "derived" / "masks" / f".m.npz.{_dead_pid()}-x1y2.tmp.npz"
        live = tmp_path / "derived" / f".metrics.parquet.{sleeper.pid}-a1b2.tmp.parquet"
        other = tmp_path / "derived" / ".hidden-user-file"
        for p in (dead, live, other):
            p.write_text("x")
        assert remove_stale_temps(tmp_path / "derived") == 1
        assert not dead.exists() and live.exists() and other.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    assert remove_stale_temps(tmp_path / "derived") == 1  # its writer is dead now


def test_an_output_lock_refuses_a_second_writer_and_dies_with_its_holder(tmp_path):
    out = tmp_path / "dataset"
    code = (
        "import sys, time\n"
        "from kerchief.fileio.atomic import output_lock\n"
        "with output_lock(sys.argv[1]):\n"
        "    print('locked', flush=True)\n"
        "    time.sleep(60)\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        busy = rf"another kerchief process \(pid {holder.pid}\)"
        with pytest.raises(ConfigError, match=busy), output_lock(out):
            pass
        holder.send_signal(signal.SIGKILL)  # as the OOM killer would
        holder.wait()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    with output_lock(out) as path:  # the kernel dropped the dead holder's lock
        assert path == lock_path(out) and path.read_text().strip() == str(os.getpid())
    assert not lock_path(out).exists()


def test_a_killed_writer_that_is_a_zombie_counts_as_dead(tmp_path):
    """A killed, unreaped writer (a zombie, as under a container init that does not reap)
    writes nothing any more: its temp files are stale."""
    import subprocess
    import time

    import psutil

    from kerchief.fileio.atomic import pid_alive, remove_stale_temps

    child = subprocess.Popen(["sleep", "0.05"])
    deadline = time.monotonic() + 60  # until it has exited, unreaped: a zombie
    while psutil.Process(child.pid).status() != psutil.STATUS_ZOMBIE:
        assert time.monotonic() < deadline, "the child did not exit"
        time.sleep(0.02)
    try:
        assert not pid_alive(child.pid)
        stale = tmp_path / f".metrics.parquet.{child.pid}-abc.tmp.parquet"
        stale.write_bytes(b"partial")
        assert remove_stale_temps(tmp_path) == 1 and not stale.exists()
    finally:
        child.wait()
    assert pid_alive(os.getpid())


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_a_rerun_recording_gets_the_umask_mode_not_0600(tmp_path, umask):
    from kerchief.sinks.rerun_sink import RerunSink
    from kerchief.twin.run import TwinRun
    from kerchief.types import SessionContext

    old = os.umask(umask)
    try:
        sink = RerunSink(tmp_path / "x.rrd")
        sink.open(SessionContext("s", TwinRun().manifest(), 30.0))
        sink.close()
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x.rrd").stat().st_mode) == 0o666 & ~umask
