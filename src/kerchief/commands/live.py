"""``kerchief live``: the unfolding dashboard in Rerun, on a replayed session or live sources."""

from __future__ import annotations

import argparse
import math

from kerchief.commands import Result, add_json_flag, add_strategy_flags
from kerchief.commands._numbers import DAY_S, PORT, duration_s, float_in, int_in
from kerchief.commands._options import (
    add_max_pair_gap_flag,
    add_processing_options,
    add_quiet_flag,
    add_rig_options,
    options_from_args,
    rig_from_args,
)
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="the Rerun dashboard: live (camera + CAN, or the twin) or a replayed session",
        description=(
            "Run the pipeline on live sources (--camera, --can) or on a recorded session at "
            "its recorded pace (--replay) and show it in Rerun: images and mask, the wrist and fingertip path, the simulated cloth, "
            "measured vs simulated unfolding, tracking error, running CV, dropped frames "
            "and frame-to-log latency. A local viewer is spawned unless --save, --serve "
            "or --screenshot is given. Servers listen on 127.0.0.1 unless --bind says "
            "otherwise."
        ),
    )
    p.add_argument("--replay", metavar="DIR", help="session folder to replay")
    p.add_argument(
        "--camera",
        metavar="SRC",
        help="live source instead of --replay: sim (the synthetic twin, with --can sim), "
        "realsense (first camera attached) or bag:PATH (a RealSense recording)",
    )
    p.add_argument(
        "--playback", metavar="FILE",
        help="with --camera realsense: play this RealSense recording (.bag/.db3) as the camera, "
        "through the same rs.pipeline and in real time (frames the stage cannot keep up with "
        "are dropped and counted, as with a camera); default: the attached camera",
    )  # fmt: skip
    p.add_argument(
        "--can",
        metavar="BUS",
        help="with --camera: sim, INTERFACE:CHANNEL (e.g. socketcan:can0) or none "
        "(default: sim with --camera sim)",
    )
    add_strategy_flags(p, params=False)
    p.add_argument(
        "--duration-s", type=duration_s(DAY_S), default=None,
        help="with --camera: stop after this many seconds (default: until Ctrl-C)",
    )  # fmt: skip
    p.add_argument(
        "--speed",
        type=float_in(0.0, 1000.0),
        default=1.0,
        help="replay speed (default 1 = real time from when the first frame is measured, "
        "dropping frames a stage cannot keep up with, as live; 0 = as fast as possible, "
        "every frame processed)",
    )
    p.add_argument(
        "--record", metavar="DIR",
        help="with --camera: also record the session (every frame the source delivered, colour "
        "as PNG, and the CAN traffic) into the new folder DIR, for 'kerchief process' later",
    )  # fmt: skip
    add_max_pair_gap_flag(p)
    p.add_argument("--save", metavar="OUT.rrd", help="also write the recording to this file")
    p.add_argument(
        "--metrics", metavar="OUT.parquet",
        help="also write the metrics table of the frames measured (process's metrics.parquet "
        "columns) to this file when the run ends (default: none)",
    )  # fmt: skip
    p.add_argument("--serve", action="store_true", help="serve the web viewer and the data stream")
    p.add_argument(
        "--bind",
        default=None,
        metavar="ADDR",
        help="address to serve on (default 127.0.0.1; needs --serve)",
    )
    p.add_argument(
        "--grpc-port", type=PORT, default=None, help="data stream port (default: a free one)"
    )
    p.add_argument(
        "--web-port", type=PORT, default=None, help="web viewer port (default: a free one)"
    )
    p.add_argument(
        "--hold", type=float_in(0.0, math.inf, allow_inf=True), default=math.inf, metavar="SECONDS",
        help="with --serve: keep serving after the replay ends (default: until Ctrl-C)",
    )  # fmt: skip
    p.add_argument(
        "--screenshot",
        metavar="OUT.png",
        help="save a screenshot from a headless viewer at the end",
    )
    p.add_argument(
        "--queue-size",
        type=int_in(1, 100_000),
        default=1,
        help="frames held between stages before dropping the oldest (default 1)",
    )
    p.add_argument("--no-viewer", action="store_true", help="do not spawn a local viewer")
    add_processing_options(p)
    add_rig_options(p)
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Result:
    from kerchief.live.dashboard import ViewerTargets, replay_session

    if args.bind is not None and not args.serve:
        raise ConfigError("--bind only applies with --serve")
    if not (args.hold >= 0):
        raise ConfigError(f"--hold must be >= 0 seconds, got {args.hold}")
    targets = ViewerTargets(
        save=args.save,
        metrics=args.metrics,
        serve=args.serve,
        bind=args.bind or "127.0.0.1",
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        screenshot=args.screenshot,
        spawn=False if args.no_viewer else None,
        hold_s=args.hold if args.serve else 0.0,
    )

    def announce(info, _viewers) -> None:
        if "web_url" in info:
            print(f"web viewer: {info['web_url']}  (data: {info['grpc_url']})", flush=True)

    if (args.replay is None) == (args.camera is None):
        raise ConfigError("give either --replay DIR or --camera sim|realsense|bag:PATH")
    options = options_from_args(args)
    if args.camera is not None:
        from kerchief.live.sources import run_live_sources

        result = run_live_sources(
            args.camera,
            args.can,
            targets,
            strategy=args.strategy,
            duration_s=args.duration_s,
            seed=args.seed,
            queue_size=args.queue_size,
            on_ready=None if args.json else announce,
            options=options,
            record_dir=args.record,
            max_pair_gap_ms=args.max_pair_gap_ms,
            rig=rig_from_args(args),
            playback=args.playback,
        )
    else:
        if args.can is not None or args.duration_s is not None or args.record is not None:
            raise ConfigError("--can, --duration-s and --record go with --camera, not --replay")
        if args.playback is not None:
            raise ConfigError("--playback FILE goes with --camera realsense, not --replay")
        if args.max_pair_gap_ms is not None:
            raise ConfigError("--max-pair-gap-ms goes with --camera realsense|bag:PATH")
        result = replay_session(
            args.replay,
            targets,
            speed=args.speed,
            options=options,
            queue_size=args.queue_size,
            on_ready=None if args.json else announce,
        )
    text = (
        f"{result['frames_logged']} of {result['frames_in']} frames logged, "
        f"{result['dropped_frames']} dropped to keep up"
        + (
            f", {result['camera_dropped_frames']} lost at the camera"
            if "camera_dropped_frames" in result
            else ""
        )
        + "; frame-to-log latency "
        f"p50 {result['latency_ms_p50']:.1f} ms, p95 {result['latency_ms_p95']:.1f} ms"
    )
    if result.get("interrupted"):
        text += " (stopped by Ctrl-C)"
    for key in ("saved", "metrics", "screenshot", "recorded"):
        if key in result:
            text += f"\n{key}: {result[key]}"
    return Result(result, text)
