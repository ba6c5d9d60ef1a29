"""Export speed: frames/s of `export_lerobot` at 640x480, per depth mode and codec, side by side.

Each row exports the same two synthetic 640x480 JPEG sessions (90 frames each) into a fresh
dataset; the time includes reading and decoding the session images, video encoding, depth
PNG encoding, parquet writing and statistics.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from kerchief.datasets.demo_session import write_demo_session
from kerchief.datasets.lerobot_export import export_lerobot

FRAMES = 90
ROWS = [("av1", "image"), ("av1", "none"), ("h264", "image"), ("av1", "video")]

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        sessions = [
            write_demo_session(
                root / f"s{i}", n_frames=FRAMES, width=640, height=480, seed=i, color_format="jpg"
            )
            for i in range(2)
        ]
        print(f"{'codec':>6} {'depth':>6} {'frames':>7} {'seconds':>8} {'frames/s':>9}")
        for n, (codec, depth) in enumerate(ROWS):
            t0 = time.perf_counter()
            summary = export_lerobot(sessions, root / f"ds{n}", codec=codec, depth=depth)
            dt = time.perf_counter() - t0
            frames = summary["total_frames"]
            print(f"{codec:>6} {depth:>6} {frames:>7} {dt:>8.2f} {frames / dt:>9.1f}")
