"""The served dashboard seen in a browser: headless Chromium with a software GL (SwiftShader)
draws the unfolding plot, not only "Loading ..." (skips where Chromium is missing)."""

from __future__ import annotations

import signal
import subprocess
import sys

import cv2
import numpy as np

from session_copies import copy_session

# Chromium's software GL: without these a headless Chromium has no WebGL/WebGPU and the
# Rerun web viewer stays on its loading screen (docs/dashboard.md)
SOFTWARE_GL = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")
WIDTH, HEIGHT = 1280, 800
MEASURED_RGB = (40, 200, 80)  # the measured unfolding series (sinks/rerun_layout.py)


def _screenshot(chromium: str, url: str, out) -> np.ndarray:
    cmd = [chromium, "--headless=new", "--no-sandbox", "--hide-scrollbars", *SOFTWARE_GL,
           f"--window-size={WIDTH},{HEIGHT}", "--virtual-time-budget=30000",
           f"--screenshot={out}", url]  # fmt: skip
    subprocess.run(cmd, capture_output=True, text=True, timeout=240, check=True)
    img = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == (HEIGHT, WIDTH)
    return img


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
        columns = 0
        for attempt in range(3):  # a loaded machine may need another look, not a longer sleep
            img = _screenshot(requires_chromium, url, tmp_path / f"served-{attempt}.png")
            columns = _series_columns(img)
            if columns > pane_w // 4:
                break
        assert columns > pane_w // 4, f"unfolding line in {columns} of {pane_w} columns"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
