"""The served dashboard seen in a browser: headless Chromium with a software GL (SwiftShader)
draws the unfolding plot, not only "Loading ..." (skips where Chromium is missing)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time

import cv2
import numpy as np

from cdp_client import DevToolsPage
from session_copies import copy_session

# Chromium's software GL: without these a headless Chromium has no WebGL/WebGPU and the
# Rerun web viewer stays on its loading screen (docs/dashboard.md)
SOFTWARE_GL = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")
WIDTH, HEIGHT = 1280, 800
MEASURED_RGB = (40, 200, 80)  # the measured unfolding series (sinks/rerun_layout.py)


@contextlib.contextmanager
def _browser(chromium: str, url: str, profile):
    """Headless Chromium with a software GL on ``url``; yields its DevTools page."""
    cmd = [chromium, "--headless=new", "--no-sandbox", "--hide-scrollbars", *SOFTWARE_GL,
           f"--window-size={WIDTH},{HEIGHT}", "--remote-debugging-port=0",
           f"--user-data-dir={profile}", url]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        for line in proc.stderr:  # "DevTools listening on ws://127.0.0.1:PORT/devtools/..."
            if "DevTools listening on" in line:
                port = int(line.split("127.0.0.1:")[1].split("/")[0])
                break
        assert port is not None, "Chromium did not open its DevTools port"
        page = DevToolsPage(port, timeout_s=300)  # a software-GL frame can take long
        page.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT,
                  deviceScaleFactor=1, mobile=False)  # fmt: skip
        try:
            yield page
        finally:
            page.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _series_columns(img: np.ndarray) -> int:
    """Columns of the unfolding pane (top right) holding the measured series' colour: a
    drawn line crosses most of the pane, its legend dot only a few columns."""
    pane = img[int(0.05 * HEIGHT) : int(0.25 * HEIGHT), int(0.66 * WIDTH) :].astype(int)
    b, g, r = pane[..., 0], pane[..., 1], pane[..., 2]
    target = np.array(MEASURED_RGB[::-1])
    near = np.abs(np.stack([b, g, r], axis=-1) - target).max(axis=-1) < 40
    return int(near.any(axis=0).sum())


def test_the_served_viewer_draws_the_unfolding_plot(
    small_twin_session, tmp_path, requires_chromium
):
    session = copy_session(small_twin_session, tmp_path / "twin")
    cmd = [sys.executable, "-m", "kerchief.cli", "live", "--replay", str(session), "--serve",
           "--hold", "600", "--speed", "0", "--no-viewer", "--no-sim", "-q"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # printed once both servers listen
        assert line.startswith("web viewer: http://127.0.0.1:"), proc.stderr.read()
        url = line.split()[2]
        pane_w = WIDTH - int(0.66 * WIDTH)
        columns, png = 0, b""
        with _browser(requires_chromium, url, tmp_path / "profile") as page:
            # look until the line is drawn (the viewer loads, then streams the recording),
            # however long a loaded machine takes: no fixed wait
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                try:
                    png = page.screenshot_png()
                except RuntimeError:  # the page is (re)loading: look again
                    time.sleep(1.0)
                    continue
                img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape[:2] == (HEIGHT, WIDTH)
                columns = _series_columns(img)
                if columns > pane_w // 4:
                    break
                time.sleep(1.0)
        (tmp_path / "served.png").write_bytes(png)
        assert columns > pane_w // 4, f"unfolding line in {columns} of {pane_w} columns"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
