"""Pipeline benchmark: processing frames/s beside decode-only frames/s of the same session, in
one run, and peak memory of a 3000-frame session over a 300-frame one.

Targets (issue 23): segment+measure >= 0.85 and whole process_session >= 0.75 of decode-only
at 640x480 (registration on); memory ratio <= 1.2. Each round times decode-only, the stage
and the whole process_session one after the other, so a load drift hits all three alike;
the ratios are the rounds' medians, printed beside their min and max. Peak memory is each
probe process's own high-water mark (VmHWM: ru_maxrss would carry the parent's across
fork), over the short session and one ten times as long made of it (``repeated_session``).
Usage: python bench/bench_pipeline.py [--long-s 100] [--short-s 10] [--rounds 7]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import figures

MEMORY_PROBE = """
import json, sys
from kerchief.processing.process import process_session
process_session(sys.argv[1], write_report=False)
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM:")][0]
print(json.dumps({"max_rss_mb": int(hwm.split()[1]) / 1024}))
"""


def repeated_session(short: Path, target: Path, times: int) -> Path:
    """A session ``times`` as long as ``short``: its frames (the same image files) and its CAN
    log played ``times`` times in a row, each pass's index rows and messages shifted by the
    session's length on their clocks (the twin's truth left out). Memory over it grows with
    what the stage keeps per frame and per message, as over a recording that long, without
    the twin's ~1.4 s of recording a session second."""
    import shutil

    import can

    shutil.copytree(short, target, ignore=shutil.ignore_patterns("derived", "truth", "can.blf"))
    lines = (short / "frames.csv").read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    device, host = ([int(r[k]) for r in rows] for k in (1, 2))
    with can.BLFReader(str(short / "can.blf")) as reader:
        messages = list(reader)
    # one pass later by a frame interval more than the pass: frames and messages stay in order
    host_step = (host[-1] - host[0]) * len(rows) // (len(rows) - 1)
    can_span_ns = int((messages[-1].timestamp - messages[0].timestamp) * 1e9) if messages else 0
    host_step = max(host_step, can_span_ns + 1_000_000)
    device_step = host_step * (device[-1] - device[0]) // (host[-1] - host[0])  # clock rate kept
    out = [lines[0]]
    for k in range(times):
        for n, r in enumerate(rows):
            out.append(",".join([str(k * len(rows) + n), str(device[n] + k * device_step),
                                 str(host[n] + k * host_step), r[3], r[4]]))  # fmt: skip
    (target / "frames.csv").write_text("\n".join(out) + "\n")
    writer = can.BLFWriter(str(target / "can.blf"))
    for k in range(times):
        for m in messages:
            writer.on_message_received(
                can.Message(timestamp=m.timestamp + k * host_step * 1e-9, arbitration_id=m.arbitration_id,
                            is_extended_id=m.is_extended_id, dlc=m.dlc, data=m.data, channel=m.channel)
            )  # fmt: skip
    writer.stop()
    return target


def decode_only_fps(session: Path) -> float:
    from kerchief.capture.session_reader import SessionReader

    reader = SessionReader(session)
    t0 = time.perf_counter()
    n = sum(1 for _ in reader.frames())
    return n / (time.perf_counter() - t0)


def pipeline_fps(session: Path) -> tuple[float, float, float]:
    """Frames/s of the frame stage alone and of the whole process_session (prep included),
    and the seconds the whole spends beyond the stage (preparation, writing the outputs)."""
    from kerchief.processing.process import process_session
    from kerchief.stage.options import ProcessOptions
    from kerchief.stage.prepare import iter_frame_records, prepare_session

    options = ProcessOptions()
    prepared = prepare_session(session, options)
    t0 = time.perf_counter()
    n = sum(1 for _ in iter_frame_records(prepared, options))
    stage_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = process_session(session, write_report=False)
    whole_s = time.perf_counter() - t0
    return n / stage_s, summary["frames"] / whole_s, whole_s - stage_s


def peak_rss_mb(session: Path) -> float:
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_PROBE, str(session)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["max_rss_mb"]


def registration_ms() -> dict[str, float]:
    """Depth-to-colour registration of one 640x480 D435 frame (depth fx 390, colour fx 613,
    14 mm baseline), the compiled path and the NumPy reference side by side (best of 10)."""
    import numpy as np

    from kerchief.metrics.registration import register_depth_to_color
    from kerchief.types import Intrinsics

    dk = Intrinsics(640, 480, 390.4, 390.4, 320.5, 238.7, 0.001)
    ck = Intrinsics(640, 480, 613.2, 613.0, 323.1, 240.9, 0.001)
    a = np.radians(0.74)
    r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([0.0143, 0.0001, 0.0003])
    rng = np.random.default_rng(0)
    depth = (1480 + rng.normal(0, 20, (480, 640))).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.07] = 0
    out = {}
    for backend in ("numba", "numpy"):
        register_depth_to_color(depth, dk, ck, r, t, backend=backend)  # compile / warm up
        times = []
        for _ in range(10):
            t0 = time.perf_counter()
            register_depth_to_color(depth, dk, ck, r, t, backend=backend)
            times.append(time.perf_counter() - t0)
        out[backend] = 1e3 * min(times)
    return out


def spread(values: list[float]) -> str:
    """min / median / max of the rounds."""
    return f"{min(values):.2f} / {statistics.median(values):.2f} / {max(values):.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--short-s", type=float, default=10.0, help="short session length (10 s, 300 frames)"
    )
    ap.add_argument(
        "--long-s",
        type=float,
        default=100.0,
        help="long session length for the memory ratio (100 s, 3000 frames): the short one repeated",
    )
    ap.add_argument("--rounds", type=int, default=7, help="alternating timing rounds (7)")
    args, _ = ap.parse_known_args()  # fmt: skip
    from kerchief.twin.run import record_twin_session

    with tempfile.TemporaryDirectory() as tmp:
        short, long = Path(tmp) / "short", Path(tmp) / "long"
        t0 = time.perf_counter()
        record_twin_session(short, "accel", duration_s=args.short_s, seed=0)
        print(f"recorded {args.short_s:.0f} s twin session in {time.perf_counter() - t0:.1f} s")
        load = os.getloadavg()[0]
        pipeline_fps(short)  # warm-up: compiled kernels loaded, caches filled, not timed
        steal = figures.Steal()
        rounds = []  # decode-only, the stage and the whole alternate, so drifts hit all alike
        for _ in range(args.rounds):
            decode = decode_only_fps(short)
            stage, whole, fixed = pipeline_fps(short)
            rounds.append((decode, stage, whole, stage / decode, whole / decode, fixed))
        load, stolen = max(load, os.getloadavg()[0]), steal.fraction()
        cols = list(zip(*rounds, strict=True))
        decode, stage, whole, stage_ratio, whole_ratio, fixed = map(statistics.median, cols)
        figures.record(decode_fps=decode, segment_measure_fps=stage, whole_fps=whole,
                       segment_measure_ratio=stage_ratio, whole_ratio=whole_ratio,
                       segment_measure_ratio_min=min(cols[3]), segment_measure_ratio_max=max(cols[3]),
                       whole_ratio_min=min(cols[4]), whole_ratio_max=max(cols[4]),
                       pipeline_rounds=args.rounds, pipeline_fixed_s=fixed,
                       pipeline_load_avg=load,
                       pipeline_steal_fraction=stolen)  # fmt: skip
        each = ", ".join(f"{r[3]:.2f}/{r[4]:.2f}" for r in rounds)
        print(f"{args.rounds} alternating rounds, stage/whole ratio per round: {each}")
        print("                        median        ratio (min / median / max)")
        print(
            f"decode only           : {decode:7.1f} frames/s  (640x480 JPEG + 16-bit PNG; "
            f"{spread(list(cols[0]))})"
        )
        print(
            f"segment + measure     : {stage:7.1f} frames/s  {spread(list(cols[3]))} (target >= 0.85)"
        )
        print(
            f"whole process_session : {whole:7.1f} frames/s  {spread(list(cols[4]))} (target >= 0.75)"
        )
        print(f"beyond the frame stage: {fixed:7.2f} s (prepare, writing; whole minus stage time)")
        print(f"load average          : {load:.1f}; CPU time stolen by the host: "
              + ("unknown" if stolen is None else f"{100 * stolen:.0f} %"))  # fmt: skip
        reg = registration_ms()
        print(
            f"depth registration    : {reg['numba']:7.1f} ms/frame compiled, {reg['numpy']:.1f} ms "
            f"NumPy reference (ratio {reg['numpy'] / reg['numba']:.1f}x; D435 640x480)"
        )
        times = max(1, round(args.long_s / args.short_s))
        t0 = time.perf_counter()
        repeated_session(short, long, times)
        print(
            f"long session: the short one {times} times in a row ({time.perf_counter() - t0:.1f} s)"
        )
        rss_short, rss_long = peak_rss_mb(short), peak_rss_mb(long)
        figures.record(rss_short_mb=rss_short, rss_long_mb=rss_long, rss_ratio=rss_long / rss_short)
        print(
            f"peak RSS: {rss_short:.0f} MB ({args.short_s * 30:.0f} frames), "
            f"{rss_long:.0f} MB ({times * args.short_s * 30:.0f} frames), ratio "
            f"{rss_long / rss_short:.2f} (target <= 1.2)"
        )


if __name__ == "__main__":
    main()
