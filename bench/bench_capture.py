"""Capture benchmarks: the synthetic twin against the wall clock, session reader throughput.

Prints, side by side in one run: seconds of session recorded per wall second by the twin
at 640x480, 30 fps (>= 1.0 means real time), the CPU seconds its two processes used
(control runs in a child process: with two free cores the twin keeps real time when each
process needs less CPU than the session lasts), where its time goes per frame, and how
many frames per second the streaming reader decodes. The load average is printed too:
on a shared machine wall-clock figures move with it.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from kerchief.capture.manifest import default_camera
from kerchief.capture.session_reader import SessionReader
from kerchief.pipeline.record import session_info
from kerchief.twin.config import TwinConfig
from kerchief.twin.render import NoiseBank, noisy_depth, rasterize, shade, triangle_shading
from kerchief.twin.rig import TwinRun, record_twin_session

DURATION_S = 5.0


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        record_twin_session(Path(tmp) / "warm", "accel", 0.3, seed=0)  # JIT, caches
        self0 = resource.getrusage(resource.RUSAGE_SELF)
        child0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        cfg = TwinConfig(control_process=True)  # as `kerchief record` runs it
        res = record_twin_session(Path(tmp) / "s", "accel", DURATION_S, seed=0, config=cfg)
        wall = time.perf_counter() - t0
        self1 = resource.getrusage(resource.RUSAGE_SELF)
        child1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_main = (self1.ru_utime + self1.ru_stime) - (self0.ru_utime + self0.ru_stime)
        cpu_ctrl = (child1.ru_utime + child1.ru_stime) - (child0.ru_utime + child0.ru_stime)
        print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        print(
            f"twin record 640x480 @30 fps: {DURATION_S:.1f} s of session in {wall:.2f} s wall "
            f"-> {DURATION_S / wall:.2f}x real time ({res.frames_written} frames, "
            f"{res.can_messages_written} CAN messages)"
        )
        print(
            f"  CPU: main process (cloth, render, encode, write) {cpu_main:.2f} s, "
            f"control process {cpu_ctrl:.2f} s, for {DURATION_S:.1f} s of session"
        )
        t0 = time.perf_counter()
        n = sum(1 for _ in TwinRun("accel", DURATION_S, seed=0).steps())
        steps_wall = time.perf_counter() - t0
        print(
            f"  twin steps only (control + cloth + render, no files): {steps_wall / n * 1e3:.1f} ms/frame"
        )
        k = default_camera().color
        th = np.arange(9) * np.pi / 4
        pts = np.stack([0.1565 * np.cos(th), 0.1565 * np.sin(th), np.full(9, 0.8)], 1)
        tris = np.stack([np.tile([0.0, 0.0, 0.8], (8, 1)), pts[:8], pts[1:9]], 1)
        bank = NoiseBank(480, 640, 0)
        t0 = time.perf_counter()
        for _ in range(50):
            depth, tri = rasterize(tris, k)
            shade(tri, triangle_shading(tris), bank)
            noisy_depth(depth, bank, 0.001)
        print(f"  render + noise only: {(time.perf_counter() - t0) / 50 * 1e3:.1f} ms/frame")
        reader = SessionReader(Path(tmp) / "s")
        t0 = time.perf_counter()
        frames = sum(1 for _ in reader.frames())
        read_wall = time.perf_counter() - t0
        print(f"session reader (decode JPEG + 16-bit PNG): {frames / read_wall:.0f} frames/s")
        t0 = time.perf_counter()
        info = session_info(Path(tmp) / "s")
        info_wall = time.perf_counter() - t0
        print(
            f"session info (index + file checks + CAN count + clock fit): {info_wall:.2f} s for "
            f"{info['frames']} frames, {info['can_messages']} CAN messages"
        )


if __name__ == "__main__":
    main()
