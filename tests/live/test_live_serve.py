"""Serving the dashboard: 127.0.0.1 unless --bind says otherwise; headless screenshot."""

from __future__ import annotations

import pytest

from kerchief.cli import main
from kerchief.errors import ConfigError
from kerchief.live.dashboard import ViewerTargets, replay_session
from kerchief.sinks import rerun_viewer as viewers
from kerchief.sinks.rerun_session import read_rrd, rrd_scalars
from session_copies import copy_session


@pytest.fixture(scope="module")
def session(small_twin_session, tmp_path_factory):
    return copy_session(small_twin_session, tmp_path_factory.mktemp("live") / "twin")


def test_serve_listens_on_localhost_only_by_default(session, tmp_path):
    seen = {}

    def inspect(info, started):
        seen["info"] = info
        seen["own"] = viewers.listening_addresses()
        seen["web"] = [viewers.listening_addresses(v.pid) for v in started]

    result = replay_session(
        session, ViewerTargets(serve=True, save=str(tmp_path / "s.rrd")), speed=0, on_ready=inspect
    )
    grpc_port = int(seen["info"]["grpc_url"].rsplit(":", 1)[1].split("/")[0])
    assert ("127.0.0.1", grpc_port) in seen["own"]  # the data stream, in this process
    web = [a for addrs in seen["web"] for a in addrs]
    assert web and all(ip == "127.0.0.1" for ip, _ in web)  # the web viewer process
    assert all(ip not in ("0.0.0.0", "::") for ip, port in seen["own"] if port == grpc_port)
    assert seen["info"]["web_url"].startswith("http://127.0.0.1:")
    # and the saved recording has every logged frame, with the live-only series
    chunks = read_rrd(tmp_path / "s.rrd")
    assert len(rrd_scalars(chunks["metrics/unfolding/measured"])) == result["frames_logged"]
    assert len(rrd_scalars(chunks["metrics/latency_ms"])) == result["frames_logged"]
    assert rrd_scalars(chunks["metrics/dropped_frames/live"]).iloc[-1] == result["dropped_frames"]


def test_explicit_bind_is_honoured(session, tmp_path):
    seen = {}
    targets = ViewerTargets(serve=True, bind="0.0.0.0", save=str(tmp_path / "b.rrd"))  # noqa: S104
    replay_session(session, targets, speed=0, max_frames=3,
                   on_ready=lambda info, started: seen.update(own=viewers.listening_addresses(),
                                                              grpc=info["grpc_url"]))  # fmt: skip
    port = int(seen["grpc"].rsplit(":", 1)[1].split("/")[0])
    assert ("0.0.0.0", port) in seen["own"]  # noqa: S104


def test_bad_command_lines_are_refused(session, capsys):
    assert main(["live", "--replay", str(session), "--bind", "0.0.0.0"]) == 2  # noqa: S104
    assert "--bind only applies with --serve" in capsys.readouterr().err
    assert main(["live", "--replay", str(session), "--serve", "--bind", "localhost:9"]) == 2
    assert "is not an IP address" in capsys.readouterr().err
    assert main(["live", "--replay", str(session), "--save", "out.txt"]) == 2
    assert "must end in .rrd" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="nothing to show"):
        ViewerTargets(spawn=False)


def test_headless_screenshot_is_not_blank(session, tmp_path, requires_vulkan):
    try:
        with viewers.headless_viewer() as empty:
            blank = viewers.take_screenshot(
                empty.url, tmp_path / "empty.png", settle_s=0.5, timeout_s=2
            )
    except viewers.ViewerError as exc:
        pytest.skip(f"headless Rerun viewer cannot start here (needs Vulkan: {exc})")
    out = tmp_path / "dash.png"
    code = main(["live", "--replay", str(session), "--speed", "0", "--screenshot", str(out)])
    assert code == 0 and out.stat().st_size > 10_000
    empty_score = viewers.colourful_fraction(blank)
    score = viewers.colourful_fraction(out)
    assert score > 0.01 and score > 5 * empty_score, (score, empty_score)


def test_serve_holds_after_the_replay_until_stopped(session, tmp_path):
    """``--serve --hold``: once the replay has ended the data stream and the web viewer stay
    up for the browser, until the stop (Ctrl-C) comes."""
    import threading
    import time

    ready, stop, seen = threading.Event(), threading.Event(), {}

    def on_ready(info, started):
        seen.update(info=info, web=started[0])
        ready.set()

    targets = ViewerTargets(serve=True, hold_s=float("inf"))
    replay = threading.Thread(
        target=lambda: seen.update(result=replay_session(
            session, targets, speed=0, max_frames=3, on_ready=on_ready, stop=stop)),
    )  # fmt: skip
    replay.start()
    try:
        assert ready.wait(120), "the servers did not start"
        deadline = time.monotonic() + 120  # the replay's stage threads end with the replay
        while any(t.name.startswith("kerchief-live-") for t in threading.enumerate()):
            assert time.monotonic() < deadline and replay.is_alive(), "the replay did not end"
            time.sleep(0.05)
        replay.join(timeout=1.0)
        assert replay.is_alive(), "stopped serving when the replay ended"
        grpc_port = int(seen["info"]["grpc_url"].rsplit(":", 1)[1].split("/")[0])
        assert ("127.0.0.1", grpc_port) in viewers.listening_addresses()
        assert viewers.listening_addresses(seen["web"].pid)  # the web viewer still serves
    finally:
        stop.set()
        replay.join(timeout=60)
    assert not replay.is_alive() and seen["result"]["frames_logged"] == 3
