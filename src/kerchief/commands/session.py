"""Session commands: ``kerchief record``, ``kerchief import folder|realsense|rosbag|can``, ``kerchief info``."""

from __future__ import annotations

import argparse
import sys

from kerchief.commands import Result, add_json_flag, add_strategy_flags
from kerchief.commands._numbers import DAY_S, SEED, duration_s
from kerchief.commands._options import (
    add_max_pair_gap_flag,
    add_quiet_flag,
    add_rig_options,
    rig_from_args,
    show_progress,
)
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record a session (synthetic twin, RealSense camera or recording) with CAN",
        description=(
            "Record RGB-D frames and CAN traffic into a session folder. --camera sim --can sim "
            "runs the synthetic twin in real time. Ctrl-C stops cleanly; what was recorded stays."
        ),
    )
    p.add_argument("--camera", default="sim", help="sim | realsense | bag:PATH (default sim)")
    p.add_argument(
        "--can", default=None,
        help="sim | INTERFACE:CHANNEL, e.g. socketcan:can0 | none (the camera alone; default: "
        "sim with --camera sim, else the rig's can.interface:can.channel, else none)",
    )  # fmt: skip
    add_strategy_flags(p, params=False)
    p.add_argument(
        "--duration-s", type=duration_s(DAY_S), default=10.0,
        help="seconds to record (default 10, at most a day)",
    )  # fmt: skip
    p.add_argument("--seed", type=SEED, default=0, help="seed of the synthetic twin (default 0)")
    p.add_argument(
        "--sim-param", action="append", metavar="NAME=VALUE",
        help="with --camera sim: a cloth parameter of the twin (repeatable), e.g. "
        "gamma_per_s=2; kept in the manifest's twin settings",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="new session folder")
    add_quiet_flag(p)
    add_rig_options(p)
    p.add_argument(
        "--camera-size", metavar="WxH",
        help="colour mode, e.g. 848x480 (overrides the rig's camera.width/height; default: "
        "the rig's, else 640x480); the twin renders its colour and depth at this size",
    )  # fmt: skip
    add_json_flag(p)
    p.set_defaults(func=run_record)

    imp = sub.add_parser("import", help="turn other recordings into a session, attach CAN logs")
    isub = imp.add_subparsers(dest="import_kind", metavar="KIND", required=True)
    f = isub.add_parser("folder", help="TUM-style image folder (rgb/, depth/, rgb.txt, depth.txt)")
    f.add_argument("src", help="image folder")
    f.add_argument("--out", required=True, help="new session folder")
    add_folder_camera_options(f)
    add_rig_options(f)
    add_quiet_flag(f)
    add_json_flag(f)
    f.set_defaults(func=run_import_folder)
    r = isub.add_parser("realsense", help="RealSense recording (.bag or .db3)")
    r.add_argument("file", help="recording file")
    r.add_argument("--out", required=True, help="new session folder")
    add_max_pair_gap_flag(r)
    add_rig_options(r)
    add_quiet_flag(r)
    add_json_flag(r)
    r.set_defaults(func=run_import_realsense)
    b = isub.add_parser(
        "rosbag",
        help="ROS bag: rosbag2 folder (MCAP or sqlite3) or ROS 1 .bag, with its CAN topics",
        description=(
            "Turn a ROS bag into a session: colour and depth image topics found by message "
            "type, intrinsics from camera_info, depth-to-colour from the realsense extrinsics "
            "topic or /tf_static, header.stamp as device time and the bag's receive time as "
            "host time; can_msgs/Frame topics go into the session's can.blf (docs/sessions.md)."
        ),
    )
    b.add_argument("bag", help="rosbag2 folder (or a file in it) or ROS 1 .bag file")
    b.add_argument("--out", required=True, help="new session folder")
    b.add_argument(
        "--color-topic", metavar="TOPIC",
        help="colour image topic (default: the only colour sensor_msgs/Image or CompressedImage "
        "topic; required when there are several)",
    )  # fmt: skip
    b.add_argument(
        "--depth-topic", metavar="TOPIC",
        help="depth image topic (default: the only 16UC1/32FC1/compressedDepth topic; required "
        "when there are several, e.g. depth/image_rect_raw and aligned_depth_to_color/image_raw)",
    )  # fmt: skip
    add_max_pair_gap_flag(b)
    add_rig_options(b)
    add_json_flag(b)
    b.set_defaults(func=run_import_rosbag)
    c = isub.add_parser(
        "can", help="attach a CAN log of any python-can format (asc, blf, trc, ...)"
    )
    c.add_argument("session", help="session folder")
    c.add_argument("logfile", help="CAN log file")
    how = c.add_mutually_exclusive_group()
    how.add_argument(
        "--replace", action="store_true",
        help="replace the CAN log the session has (default: a session that has one is "
        "refused and its log kept)",
    )  # fmt: skip
    how.add_argument(
        "--append", action="store_true",
        help="merge this log into the one the session has, by time; a message in both "
        "(same time, id and data) is kept once and counted as a duplicate (default: off)",
    )  # fmt: skip
    add_quiet_flag(c)
    add_json_flag(c)
    c.set_defaults(func=run_import_can)

    i = sub.add_parser("info", help="what a session holds: frames, CAN, clock fit, problems")
    i.add_argument("session", help="session folder")
    add_json_flag(i)
    i.set_defaults(func=run_info)


def _progress(args: argparse.Namespace):
    """A progress line on stderr, ended by :func:`_end_progress`; None with --quiet/--json."""
    if not show_progress(args):
        return None

    def show(frames: int, can_messages: int, dropped: int) -> None:
        sys.stderr.write(f"\rframes {frames}  CAN messages {can_messages}  drops {dropped}   ")
        sys.stderr.flush()

    return show


def _end_progress(args: argparse.Namespace) -> None:
    if show_progress(args):
        sys.stderr.write("\n")


def _with_camera_size(rig, size: str | None):
    """``rig`` with ``--camera-size WxH`` as camera.width/height overrides (a default rig
    when there is none)."""
    if size is None:
        return rig
    from kerchief.capture.rig import Rig

    w, sep, h = size.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and int(w) > 0 and int(h) > 0):
        raise ConfigError(f"--camera-size {size!r}: give WIDTHxHEIGHT, e.g. 848x480")
    return (rig or Rig()).with_overrides(**{"camera.width": int(w), "camera.height": int(h)})


def run_record(args: argparse.Namespace) -> Result:
    from kerchief.modelling.runs import parse_assignments
    from kerchief.recording.record import record

    rig = _with_camera_size(rig_from_args(args), args.camera_size)
    sim_params = parse_assignments(args.sim_param, "--sim-param")
    can = args.can
    if can is None:
        can = "sim" if args.camera == "sim" else "none" if rig is None else rig.bus_spec()
    out = record(
        args.out, args.camera, can, args.strategy, args.duration_s, args.seed,
        progress=_progress(args), rig=rig, sim_params=sim_params,
    )  # fmt: skip
    _end_progress(args)
    state = " (interrupted)" if out.get("interrupted") else ""
    return Result(
        out,
        f"recorded {out['frames']} frames and {out['can_messages']} CAN messages to {out['out']}{state}",
    )


def add_folder_camera_options(p: argparse.ArgumentParser) -> None:
    """The camera behind an image folder (default: TUM freiburg1, 5000 depth units/m)."""
    g = p.add_argument_group("camera (default: TUM fr1 intrinsics, depth 1/5000 m per unit)")
    for name in ("fx", "fy"):
        g.add_argument(f"--{name}", type=float, metavar="PX", help=f"colour focal length {name}")
    for name in ("cx", "cy"):
        g.add_argument(f"--{name}", type=float, metavar="PX", help=f"colour principal point {name}")
    g.add_argument(
        "--depth-scale", type=float, metavar="M",
        help="metres per depth unit (0.001 for millimetre depth; TUM: 0.0002)",
    )  # fmt: skip
    g.add_argument(
        "--calibration", metavar="FILE",
        help="JSON calibration instead of the flags: colour (and depth) intrinsics, depth "
        "scale, depth-to-colour transform (docs/sessions.md)",
    )  # fmt: skip


def folder_camera_from_args(args: argparse.Namespace) -> dict:
    """ImageFolderSource keyword arguments the camera flags describe."""
    from kerchief.sources.folder import FolderCalibration, load_calibration

    pinhole = [getattr(args, k, None) for k in ("fx", "fy", "cx", "cy")]
    depth_scale = getattr(args, "depth_scale", None)
    if getattr(args, "calibration", None):
        if any(v is not None for v in pinhole) or depth_scale is not None:
            raise ConfigError(
                "--calibration already holds the camera: drop --fx/--fy/--cx/--cy/--depth-scale"
            )
        return {"calibration": load_calibration(args.calibration)}
    if any(v is not None for v in pinhole):
        if any(v is None for v in pinhole):
            raise ConfigError("give all of --fx --fy --cx --cy (the colour camera's intrinsics)")
        extra = {} if depth_scale is None else {"depth_scale_m": depth_scale}
        return {"calibration": FolderCalibration(tuple(pinhole), **extra)}
    if depth_scale is not None:
        FolderCalibration((1.0, 1.0, 0.0, 0.0), depth_scale)  # checks the value
        return {"depth_scale_m": depth_scale}
    return {}


def run_import_folder(args: argparse.Namespace) -> Result:
    from kerchief.recording.record import import_folder

    camera = folder_camera_from_args(args)
    out = import_folder(
        args.src, args.out, rig=rig_from_args(args), camera=camera, progress=_progress(args)
    )
    _end_progress(args)
    return Result(out, f"imported {out['frames']} frames into {out['out']}")


def run_import_realsense(args: argparse.Namespace) -> Result:
    from kerchief.recording.record import import_realsense

    out = import_realsense(
        args.file, args.out, max_pair_gap_ms=args.max_pair_gap_ms, rig=rig_from_args(args),
        progress=_progress(args),
    )  # fmt: skip
    _end_progress(args)
    extra = "".join(f"\n  {p}" for p in out["problems"])
    return Result(out, f"imported {out['frames']} frames into {out['out']}{extra}")


def run_import_rosbag(args: argparse.Namespace) -> Result:
    from kerchief.recording.record import import_rosbag

    out = import_rosbag(
        args.bag, args.out, args.color_topic, args.depth_topic,
        max_pair_gap_ms=args.max_pair_gap_ms, rig=rig_from_args(args),
    )  # fmt: skip
    extra = "".join(f"\n  {p}" for p in out["problems"])
    return Result(
        out,
        f"imported {out['frames']} frames and {out['can_messages']} CAN messages into "
        f"{out['out']}{extra}",
    )


def run_import_can(args: argparse.Namespace) -> Result:
    from kerchief.recording.record import import_can

    out = import_can(args.session, args.logfile, replace=args.replace, append=args.append)
    extra = "".join(f"\n  {p}" for p in out["problems"])
    if out["appended"]:
        extra = (
            f" ({out['duplicates']} already there; {out['can_messages_in_session']} in all){extra}"
        )
    return Result(out, f"attached {out['can_messages']} CAN messages to {out['session']}{extra}")


def run_info(args: argparse.Namespace) -> Result:
    from kerchief.recording.record import session_info

    info = session_info(args.session)
    clock = info["clock"]
    lines = [
        f"session      {info['session']}",
        f"frames       {info['frames']} ({info['dropped_frames']} dropped, "
        f"{info['duplicated_frames']} duplicated)",
        f"duration     {info['duration_s']:.3f} s at {info['fps'] or 0:.3f} fps",
        f"CAN          {info['can_messages']} messages ({info['can_unknown']} unknown ids)",
    ]
    if clock["drift_ppm"] is not None:
        lines.append(
            f"clock        offset {clock['offset_ms']:.3f} ms, drift {clock['drift_ppm']:.2f} ppm, "
            f"residual {clock['residual_ms']:.3f} ms"
        )
    lines += [f"problem      {p}" for p in info["problems"]]
    return Result(info, "\n".join(lines))
