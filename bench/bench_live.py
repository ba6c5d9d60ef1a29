"""Live dashboard: replay a 10 s twin session at 30 fps through the pipeline into Rerun.

Prints, side by side: frame-to-log latency (p50/p95, first vs second half: a growing
backlog would show as a larger second half), dropped frames, and the same when the
processing stage is artificially slowed by --slow-ms per frame.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import figures
from kerchief.live.dashboard import ViewerTargets, replay_session
from kerchief.twin.run import record_twin_session


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--slow-ms", type=float, default=50.0)
    args, _ = ap.parse_known_args()
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "twin"
        record_twin_session(session, "accel", duration_s=args.duration_s, seed=0)
        rows = []
        load = os.getloadavg()[0]
        stolen = None  # the real-time run's, set below
        for label, delay in (
            ("real time", 0.0),
            (f"+{args.slow_ms:.0f} ms/frame", args.slow_ms / 1e3),
        ):
            targets = ViewerTargets(save=str(Path(tmp) / "live.rrd"))
            steal = figures.Steal()
            r = replay_session(session, targets, speed=1.0, extra_delay_s=delay)
            rows.append((label, r))
            if delay == 0.0:  # `kerchief live --replay` at --speed 1, registration on
                stolen = steal.fraction()
                figures.record(live_p95_ms=r["latency_ms_p95"], live_p50_ms=r["latency_ms_p50"],
                               live_dropped=r["dropped_frames"], live_frames=r["frames_in"],
                               live_load_avg=max(load, os.getloadavg()[0]),
                               live_steal_fraction=stolen)  # fmt: skip
        print(
            f"replay of a {args.duration_s:.0f} s twin session (640x480, 30 fps), classical segmenter, --save"
        )
        print(f"{'run':>16} {'frames':>7} {'logged':>7} {'dropped':>8} {'p50 ms':>7} {'p95 ms':>7} "
              f"{'p95 1st half':>13} {'p95 2nd half':>13} {'max queue':>10}")  # fmt: skip
        for label, r in rows:
            print(
                f"{label:>16} {r['frames_in']:>7} {r['frames_logged']:>7} {r['dropped_frames']:>8} "
                f"{r['latency_ms_p50']:>7.1f} {r['latency_ms_p95']:>7.1f} "
                f"{r['latency_ms_p95_first_half']:>13.1f} {r['latency_ms_p95_second_half']:>13.1f} "
                f"{r['max_queue_depth']:>10}"
            )
        print(
            "target: p95 exposure-to-logged latency <= 40 ms and 0 dropped at real time "
            f"(idle two-core machine), second half not above the first; load average {load:.1f}"
            + (
                ""
                if stolen is None
                else f"; CPU time stolen by the host at real time {100 * stolen:.0f} %"
            )
        )


if __name__ == "__main__":
    main()
