"""Depth-to-colour registration of the real D435 frame: kerchief against librealsense.

Reads librealsense's own D435 recording (tests/data/README.md) with pyrealsense2 and times,
on the same frameset and interleaved (so load hits both alike), librealsense's
``rs.align(rs.stream.color).process(frameset)`` and kerchief's ``register_depth_to_color``
with the calibration pyrealsense2 reports. Target (issue 23): kerchief <= 0.5x rs.align.
Both run on the calling thread alone (rs.align's thread CPU time equals its process CPU
time), so each call's thread CPU time is its cost whatever else the box runs; wall times are
printed beside (on a loaded box they add the time the thread waited for a core).
Skips, saying why, without pyrealsense2 or the file.
Usage: python bench/bench_registration.py [--repeats 100]
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import time
from pathlib import Path

import figures

ROOT = Path(__file__).resolve().parents[1]
BAG = "single_depth_color_640x480.bag"
BAG_SHA256 = "f52333d593babdd569425d032b8083b733cdc1c4bd0999c9b7f852fd6971f247"
SEARCH = (ROOT / "tests" / "data" / "realsense", ROOT.parent / "shared" / "data" / "realsense")
KEYS = ("registration_ms", "rs_align_ms")


def find_bag() -> Path | None:
    for folder in SEARCH:
        path = folder / BAG
        if path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == BAG_SHA256:
            return path
    return None


def first_frameset(rs, path: Path):
    """The recording's first frameset with depth and colour, kept beyond the pipeline."""
    pipe, cfg = rs.pipeline(), rs.config()
    cfg.enable_device_from_file(str(path), repeat_playback=False)
    profile = pipe.start(cfg)
    profile.get_device().as_playback().set_real_time(False)
    try:
        while True:
            ok, frames = pipe.try_wait_for_frames(10000)  # generous: a loaded box
            if not ok:
                raise SystemExit(f"no frameset with depth and colour in {path}")
            if frames.get_depth_frame() and frames.get_color_frame():
                frames.keep()
                return pipe, frames
    except BaseException:
        pipe.stop()
        raise


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=100, help="interleaved timings (default 100)")
    args, _ = ap.parse_known_args()
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        figures.skipped(f"pyrealsense2 not importable ({exc})", *KEYS)
        print(f"skipped: pyrealsense2 not importable ({exc}); pip install pyrealsense2")
        return
    path = find_bag()
    if path is None:
        reason = f"{BAG} (sha256 {BAG_SHA256[:12]}...) not in {', '.join(map(str, SEARCH))}"
        figures.skipped(reason, *KEYS)
        print(f"skipped: {reason}")
        return
    import numpy as np

    from kerchief.metrics.registration import register_depth_to_color
    from kerchief.types import Intrinsics

    pipe, frames = first_frameset(rs, path)
    try:
        dprof = frames.get_depth_frame().profile.as_video_stream_profile()
        cprof = frames.get_color_frame().profile.as_video_stream_profile()
        scale = frames.get_depth_frame().get_units()
        di, ci = dprof.get_intrinsics(), cprof.get_intrinsics()
        dk = Intrinsics(di.width, di.height, di.fx, di.fy, di.ppx, di.ppy, scale)
        ck = Intrinsics(ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy, scale)
        ext = dprof.get_extrinsics_to(cprof)
        rot = np.reshape(ext.rotation, (3, 3)).T  # librealsense stores it column-major
        shift = np.asarray(ext.translation)
        raw = np.asanyarray(frames.get_depth_frame().get_data()).copy()
        align = rs.align(rs.stream.color)

        def theirs() -> None:
            align.process(frames).get_depth_frame().get_data()

        def ours() -> None:
            register_depth_to_color(raw, dk, ck, rot, shift)

        theirs(), ours()  # warm up (Numba cache load, librealsense's tables)
        t_rs, t_k, w_rs, w_k = [], [], [], []
        load = figures.load_avg()
        for _ in range(args.repeats):
            for fn, cpu, wall in ((theirs, t_rs, w_rs), (ours, t_k, w_k)):
                c0, t0 = time.thread_time(), time.perf_counter()
                fn()
                cpu.append(time.thread_time() - c0)
                wall.append(time.perf_counter() - t0)
        load = max(load, figures.load_avg())
    finally:
        pipe.stop()
    med_rs, med_k = statistics.median(t_rs) * 1e3, statistics.median(t_k) * 1e3
    per_pair = statistics.median(k / r for k, r in zip(t_k, t_rs, strict=True))
    wall_rs, wall_k = statistics.median(w_rs) * 1e3, statistics.median(w_k) * 1e3
    print(
        f"real D435 frame 640x480 ({(raw > 0).mean():.0%} valid depth), {args.repeats} interleaved"
    )
    print(f"rs.align          : median {med_rs:6.2f} ms CPU, {wall_rs:6.2f} ms wall")
    print(f"kerchief (Numba)  : median {med_k:6.2f} ms CPU, {wall_k:6.2f} ms wall")
    print(
        f"ratio kerchief/rs : {med_k / med_rs:.2f} CPU (target <= 0.5), {per_pair:.2f} median per "
        f"pair, {wall_k / wall_rs:.2f} wall; load average {load:.1f}"
    )
    figures.record(registration_ms=med_k, rs_align_ms=med_rs, registration_ratio=med_k / med_rs,
                   registration_wall_ms=wall_k, rs_align_wall_ms=wall_rs,
                   registration_load_avg=load)  # fmt: skip


if __name__ == "__main__":
    main()
