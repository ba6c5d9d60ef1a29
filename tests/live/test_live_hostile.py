"""`kerchief live` under bad arguments and signals: refused before touching outputs, and a
SIGTERM stops the web viewer it started instead of leaving it listening."""

from __future__ import annotations

import signal
import subprocess
import sys

import psutil
import pytest

from kerchief.cli import main
from session_copies import copy_session


@pytest.fixture(scope="module")
def session(small_twin_session, tmp_path_factory):
    return copy_session(small_twin_session, tmp_path_factory.mktemp("live-hostile") / "twin")


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--speed", "nan"], "--speed"),
        (["--speed", "-1"], "--speed"),
        (["--grpc-port", "-1", "--serve"], "--grpc-port"),
        (["--web-port", "70000", "--serve"], "--web-port"),
        (["--queue-size", "0"], "--queue-size"),
        (["--hold", "nan", "--serve"], "--hold"),
    ],
)
def test_bad_numbers_fail_before_an_old_recording_is_touched(
    session, tmp_path, capsys, extra, flag
):
    old = tmp_path / "OLD.rrd"
    old.write_bytes(b"an earlier recording")
    code = main(["live", "--replay", str(session), "--save", str(old), "--no-viewer", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and f"argument {flag}:" in err, err
    assert old.read_bytes() == b"an earlier recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OLD.rrd"]


def test_sigterm_stops_the_served_viewer(session, tmp_path):
    cmd = [sys.executable, "-m", "kerchief.cli", "live", "--replay", str(session), "--serve",
           "--hold", "120", "--speed", "0", "--no-viewer", "--save", str(tmp_path / "s.rrd")]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # printed once both servers listen
        assert line.startswith("web viewer: http://127.0.0.1:"), proc.stderr.read()
        children = psutil.Process(proc.pid).children(recursive=True)
        assert children  # the rerun web viewer
        ports = {c.laddr.port for ch in children for c in ch.net_connections("inet")
                 if c.status == psutil.CONN_LISTEN}  # fmt: skip
        assert ports
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)  # waits on the exit, draining stderr meanwhile
        # stopped as by Ctrl-C, not killed (143) nor aborted (-6): stderr says why if not
        assert proc.returncode in (0, 130), err[-3000:]
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, alive
        listening = {c.laddr.port for c in psutil.net_connections("inet")
                     if c.status == psutil.CONN_LISTEN}  # fmt: skip
        assert not ports & listening
        assert (tmp_path / "s.rrd").is_file()  # the recording was finished, not cut
        assert not list(tmp_path.glob(".*.tmp*"))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
