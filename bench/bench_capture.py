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

from kerchief.capture.session_reader import SessionReader
from kerchief.recording.record import session_info
from kerchief.twin.config import TwinConfig
from kerchief.twin.render import fan_attributes, fan_triangles, rasterize
from kerchief.twin.run import TwinRun, record_twin_session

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
        # the D435-like rig's two renders of one frame: colour (raster + shading) and depth
        # (raster in the depth frame + background + stereo artefacts + noise)
        run = TwinRun("accel", 2.0, seed=0)
        for _ in run.steps():
            pass
        p, sc = run.params, run.config.scene
        offset = np.array([0.0, 0.0, run.config.camera.distance_m])
        tris = fan_triangles(run._depth_state[1], run._depth_state[0], offset)
        t0 = time.perf_counter()
        for _ in range(50):
            attrs = fan_attributes(tris, p.material_xy_m, sc.light_dir, sc.ambient)
            _, tri, attr_img = rasterize(tris, run.sensors.color, attrs)
            run._shader(tri, attr_img)
        color_ms = (time.perf_counter() - t0) / 50 * 1e3
        t0 = time.perf_counter()
        for _ in range(50):
            run.depth_sensor(tris)
        depth_ms = (time.perf_counter() - t0) / 50 * 1e3
        print(f"  render only: colour {color_ms:.1f} ms/frame, depth {depth_ms:.1f} ms/frame")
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
