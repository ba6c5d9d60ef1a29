"""Where a frame's time goes: per-stage CPU time of the measuring stage on a D435 twin session.

Runs each stage of ``measure_frames`` one after the other on one thread (decode, depth
registration, classical segmentation, per-frame measurement with soft edges, the wrist
signals from the replayed CAN log, the incremental simulator's ensemble) and reports each
one's median thread CPU time per frame: the stages' own cost, whatever else the box runs. (Not a bench
of its own: run_all only runs bench_*.py; docs/performance.md quotes it.)
``--split`` also times the measuring pass's two calls on each frame again, one by one (the
soft edge's coverage, the pinhole area with it), and names them beside ``measure``.
``--threads`` then runs the real stage (``iter_frame_records``, its threads as laid out)
over the session after a decode-only pass, and reports per thread name its CPU and its
run-queue wait a frame (``/proc/self/task/*/schedstat``, sampled every 20 ms while it
runs), how busy it kept a core, and the stage's wall time a frame beside decode-only's.
Usage: python bench/profile_stages.py [--duration-s 3] [--split] [--threads]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration-s", type=float, default=3.0, help="twin session length (3)")
    ap.add_argument(
        "--split",
        action="store_true",
        help="also time the measuring pass's coverage and area calls (off)",
    )
    ap.add_argument("--threads", action="store_true",
                    help="also the real stage's per-thread CPU and wall a frame (off)")  # fmt: skip
    args = ap.parse_args()
    from kerchief.segmentation.classical import ClassicalConfig, ClassicalTracker
    from kerchief.stage.measure import frame_values
    from kerchief.stage.options import ProcessOptions
    from kerchief.stage.prepare import RecordedContext, prepare_session
    from kerchief.twin.run import record_twin_session

    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "twin"
        record_twin_session(session, "accel", duration_s=args.duration_s, seed=0)
        options = ProcessOptions()
        prepared = prepare_session(session, options)
        context = RecordedContext(prepared, options)
        cal = prepared.calibration
        tracker = ClassicalTracker(ClassicalConfig(depth_scale=cal.depth.depth_scale), 0)
        stages: dict[str, list[float]] = {"decode": [], "register": [], "segment": [],
                                          "measure": [], "signals": [], "simulate": []}  # fmt: skip
        frames = iter(prepared.reader.frames())
        split: dict[str, list[float]] = {}
        load = os.getloadavg()[0]
        while True:
            c0 = time.thread_time()
            frame = next(frames, None)
            if frame is None:
                break
            c1 = time.thread_time()
            frame = cal.registered(frame, options.register_depth)
            c2 = time.thread_time()
            mask = tracker.step(frame, options.prompt() if not stages["decode"] else None)
            c3 = time.thread_time()
            frame_values(frame, mask, cal, options.area_form)
            c4 = time.thread_time()
            t_ns = context.time_ns(frame)
            context.signals(frame, t_ns)
            c5 = time.thread_time()
            if options.simulate:
                context.simulated(frame, t_ns)
            c6 = time.thread_time()
            ticks = (c0, c1, c2, c3, c4, c5, c6)
            for name, a, b in zip(stages, ticks, ticks[1:], strict=False):
                stages[name].append((b - a) * 1e3)
            if args.split:
                for name, ms in _measure_split(frame, mask, cal).items():
                    split.setdefault(name, []).append(ms)
        n = len(stages["decode"])
        print(f"{n} frames 640x480 (D435 twin, registration on), median CPU ms per frame:")
        for name, ms in stages.items():
            print(f"  {name:9s} {statistics.median(ms):6.2f}")
        total = sum(statistics.median(ms) for ms in stages.values())
        print(f"  {'sum':9s} {total:6.2f}   load average {max(load, os.getloadavg()[0]):.1f}")
        for name, ms in split.items():
            print(f"    measure: {name:9s} {statistics.median(ms):6.2f}")
        # the CAN log is decoded a chunk at a time, on the frames that need the next chunk:
        # the mean carries that cost, the median does not
        mean = statistics.mean(stages["signals"][1:])
        print(f"  signals mean {mean:.2f} ms a frame (frames 2..{n}; chunks of the log included)")
        pairs = zip(stages["signals"][1:], stages["simulate"][1:], strict=True)
        both = statistics.mean(a + b for a, b in pairs)
        print(f"  signals + simulate mean {both:.2f} ms a frame (issue 23: <= 0.6)")
        if args.threads:
            _thread_profile(session, options)


def _thread_profile(session: Path, options) -> None:
    """The stage's threads as laid out: CPU and run-queue wait a frame per thread name."""
    import collections
    import threading

    from kerchief.capture.session_reader import SessionReader
    from kerchief.stage.prepare import iter_frame_records, prepare_session

    t0 = time.perf_counter()
    n = sum(1 for _ in SessionReader(session).frames())
    decode_s = time.perf_counter() - t0
    prepared = prepare_session(session, options)
    first: dict[int, tuple[int, int]] = {}
    last: dict[int, tuple[int, int]] = {}
    names: dict[int, str] = {}
    done = threading.Event()

    def sample() -> None:
        for t in threading.enumerate():
            names.setdefault(t.native_id, t.name)
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/schedstat") as f:
                    cpu, wait = map(int, f.read().split()[:2])
            except OSError:
                continue  # a thread that ended between the listing and the read
            first.setdefault(int(tid), (cpu, wait))
            last[int(tid)] = (cpu, wait)

    def sampler() -> None:
        while not done.wait(0.02):
            sample()

    watcher = threading.Thread(target=sampler, name="profile-sampler", daemon=True)
    sample()
    watcher.start()
    t0 = time.perf_counter()
    frames = sum(1 for _ in iter_frame_records(prepared, options))
    wall = time.perf_counter() - t0
    done.set()
    watcher.join()
    sample()
    groups: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for tid, (cpu, wait) in last.items():
        name = names.get(tid, "native (OpenCV, OpenBLAS, numba)")
        if name == "profile-sampler":
            continue
        g = groups[name.rstrip("_0123456789")]
        g[0] += (cpu - first[tid][0]) / 1e6 / frames
        g[1] += (wait - first[tid][1]) / 1e6 / frames
        g[2] += 1
    busy = sum(g[0] for g in groups.values()) * frames / 1e3 / wall
    print(
        f"stage threads ({frames} frames): wall {1e3 * wall / frames:.2f} ms a frame, "
        f"decode-only {1e3 * decode_s / n:.2f} (ratio {decode_s / n / (wall / frames):.2f}); "
        f"{busy:.2f} cores busy; load average {os.getloadavg()[0]:.1f}"
    )
    for name, (cpu, wait, count) in sorted(groups.items(), key=lambda kv: -kv[1][0]):
        print(f"  {name:34s} x{count}  CPU {cpu:5.2f} ms a frame, run-queue wait {wait:5.2f},"
              f" busy {100 * cpu * frames / 1e3 / wall:4.0f} %")  # fmt: skip


def _measure_split(frame, mask, cal) -> dict[str, float]:
    """Thread CPU ms of frame_values' two calls, one after the other, as it makes them."""
    import numpy as np

    from kerchief.metrics.area import pinhole_area
    from kerchief.metrics.kernel_common import bbox
    from kerchief.segmentation.soft_edge import edge_coverage_boxed

    k = cal.measuring
    mask = np.asarray(mask, bool)
    c0 = time.thread_time()
    box = bbox(mask.view(np.uint8))
    coverage, coverage_box = edge_coverage_boxed(frame.color, mask, box)
    c1 = time.thread_time()
    pinhole_area(mask, frame.depth, k.fx, k.fy, k.depth_scale, cx=k.cx, cy=k.cy,
                 coverage=coverage, mask_box=box, coverage_box=coverage_box)  # fmt: skip
    c2 = time.thread_time()
    return {"coverage": (c1 - c0) * 1e3, "area": (c2 - c1) * 1e3}


if __name__ == "__main__":
    main()
