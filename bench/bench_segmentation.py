"""Segmentation speed, printed side by side in one run (not a timed test).

* classical segmenter, frames/s at 640x480 on one thread (OpenCV threads set to 1), and
  its thread CPU ms a frame after the first (``classical_ms_per_frame`` in results.json);
* its per-frame step on a registered 10 s D435 twin session (``classical_twin_median_ms``,
  issue 23's ≤ 1.5 ms) and a colour-only first frame (GrabCut; the star scene without its
  depth, ``classical_colour_first_frame_ms``, issue 23's ≤ 150 ms);
* SAM-2.1 tiny (random weights: speed does not depend on them) seconds per tracked frame
  at image sizes 256 and 1024 on CPU, once its 7-frame memory bank is full;
* the same on CUDA, as frames/s, when a GPU is visible.

Run: ``.venv/bin/python bench/bench_segmentation.py [--frames N] [--sam2-frames N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import figures
from kerchief.segmentation import ClassicalSegmenter
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.synthetic import StarScene


def bench_classical(n: int) -> None:
    """Frames/s of the whole sequence, and thread CPU ms per frame after the first: the
    first frame is the initialisation and, once per process, the compiled kernels' load
    from Numba's cache (reported apart, in s)."""
    cv2.setNumThreads(1)
    scene = StarScene()
    pairs = list(scene.frames(n))
    frames = [f for f, _ in pairs]
    load = figures.load_avg()
    start, cpu_start = time.perf_counter(), time.process_time()
    masks, ticks = [], [time.thread_time()]
    for result in ClassicalSegmenter().segment(frames):
        masks.append(result.mask)
        ticks.append(time.thread_time())
    dt, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    worst = min(iou(m, t) for m, (_, t) in zip(masks, pairs, strict=True))
    per_frame = np.diff(ticks) * 1e3
    steady_ms, median_ms = float(per_frame[1:].mean()), float(np.median(per_frame[1:]))
    load = max(load, figures.load_avg())
    print(
        f"classical  640x480  1 thread : {n / dt:7.1f} frames/s  "
        f"({1000 * dt / n:.2f} ms/frame wall, {n / cpu:.1f} frames/s of CPU time; "
        f"worst IoU {worst:.3f}, {n} frames)\n"
        f"           after the first frame: {steady_ms:.2f} ms CPU a frame (median "
        f"{median_ms:.2f}); first frame {per_frame[0] / 1e3:.2f} s; load average {load:.1f}"
    )
    figures.record(classical_ms_per_frame=steady_ms, classical_median_ms=median_ms,
                   classical_first_frame_s=float(per_frame[0] / 1e3),
                   classical_worst_iou=float(worst), segmentation_load_avg=load)  # fmt: skip


def bench_twin_and_first_frame(duration_s: float) -> None:
    """Thread CPU of ``ClassicalTracker.step`` on a registered D435 twin session (median
    after the first frame; the kernels loaded by a first pass), and of a colour-only first
    frame (the star scene's first frame without depth: the GrabCut initialisation), the
    median of 5."""
    from kerchief.segmentation.classical import ClassicalConfig, ClassicalTracker
    from kerchief.stage.options import ProcessOptions
    from kerchief.stage.prepare import prepare_session
    from kerchief.twin.run import record_twin_session
    from kerchief.types import Frame

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "twin"
        record_twin_session(session, "accel", duration_s=duration_s, seed=0)
        options = ProcessOptions()
        prepared = prepare_session(session, options)
        cal = prepared.calibration
        frames = [cal.registered(f, options.register_depth) for f in prepared.reader.frames()]
    config = ClassicalConfig(depth_scale=cal.depth.depth_scale)
    load = figures.load_avg()
    for _ in range(2):  # the first pass loads the compiled kernels
        tracker, steps = ClassicalTracker(config, 0), []
        for frame in frames:
            t0 = time.thread_time()
            tracker.step(frame)
            steps.append(time.thread_time() - t0)
    step_ms = np.array(steps) * 1e3
    colour = next(iter(StarScene().frames(1)))[0]
    colour = Frame(colour.index, colour.t_ns, colour.color, None)
    first = []
    for _ in range(5):
        t0 = time.thread_time()
        ClassicalTracker(ClassicalConfig(), 0).step(colour)
        first.append((time.thread_time() - t0) * 1e3)
    load = max(load, figures.load_avg())
    median_ms, first_ms = float(np.median(step_ms[1:])), float(np.median(first))
    print(
        f"classical  twin {len(frames)} frames: step {median_ms:.2f} ms CPU median "
        f"(mean {step_ms[1:].mean():.2f}; depth start {step_ms[0]:.1f} ms); colour-only "
        f"first frame {first_ms:.0f} ms (median of 5); load average {load:.1f}"
    )
    figures.record(classical_twin_median_ms=median_ms, classical_colour_first_frame_ms=first_ms,
                   classical_twin_load_avg=load)  # fmt: skip


def bench_sam2(n: int, sizes: list[int]) -> None:
    try:
        import torch
        from sam2.build_sam import build_sam2_video_predictor

        from kerchief.segmentation.sam2_segmenter import (
            DEFAULT_CONFIG,
            RepromptPolicy,
            Sam2Config,
            Sam2Segmenter,
        )
    except ImportError as exc:
        print(f"sam2       skipped: {exc}")
        return
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "random_tiny.pt"
        model = build_sam2_video_predictor(DEFAULT_CONFIG, None, device="cpu")
        torch.save({"model": model.state_dict()}, ckpt)
        del model
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
        scene = StarScene()
        frames = [f for f, _ in scene.frames(n + 1)]
        for device in devices:
            for size in sizes:
                cfg = Sam2Config(
                    ckpt, image_size=size, device=device, reprompt=RepromptPolicy(enabled=False)
                )
                seg = Sam2Segmenter(cfg)
                times = []
                last = time.perf_counter()
                for _ in seg.segment(frames):
                    if device == "cuda":
                        torch.cuda.synchronize()
                    now = time.perf_counter()
                    times.append(now - last)
                    last = now
                # frame 0 is the prompt; frames 1-6 fill the memory bank (7 memories), each
                # with new tensor shapes (slow the first time); from frame 7 on it is steady
                steady = times[7:] or times[1:]
                per = sum(steady) / len(steady)
                filling = sum(times[1:7]) / max(1, len(times[1:7]))
                line = f"sam2.1-t   {device:4s} {size:4d}^2    : {per:7.3f} s/frame"
                if device == "cuda":
                    line += f"  ({1 / per:.1f} frames/s)"
                print(
                    line + f"  (steady, {len(steady)} frames; prompt {times[0]:.2f} s, "
                    f"frames 1-6 {filling:.2f} s each; 640x480 in)"
                )
                del seg
                if device == "cuda":
                    torch.cuda.empty_cache()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="classical frames")
    parser.add_argument("--sam2-frames", type=int, default=10, help="tracked SAM-2 frames per size")
    parser.add_argument("--sizes", default="256,1024", help="SAM-2 image sizes")
    parser.add_argument("--twin-s", type=float, default=10.0, help="twin session length, s")
    args, _ = parser.parse_known_args()
    bench_classical(args.frames)
    bench_twin_and_first_frame(args.twin_s)
    if args.sam2_frames > 0:
        bench_sam2(args.sam2_frames, [int(s) for s in args.sizes.split(",")])


if __name__ == "__main__":
    main()
