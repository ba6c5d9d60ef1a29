"""``kerchief rig``: describe your own rig once (camera, CAN protocol, wrist, cloth)."""

from __future__ import annotations

import argparse
from pathlib import Path

from kerchief.commands import Result, add_json_flag
from kerchief.commands._options import add_processing_options, options_from_args
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    rig = sub.add_parser(
        "rig",
        help="a rig file: your camera, CAN protocol, wrist geometry and cloth, described once",
        description=(
            "A rig file (TOML) describes the camera, the CAN bus and its protocol (DBC and "
            "signal map), the wrist's geometry and limits, the handkerchief and the default "
            "segmenter. `record`, `live` and `import` take --rig FILE and store the resolved "
            "rig in the session, so every later command decodes and measures it the same way. "
            "Workflow: rig init --out my.toml, edit, rig check my.toml, record --rig my.toml."
        ),
    )
    rsub = rig.add_subparsers(dest="rig_command", metavar="RIG_COMMAND", required=True)
    i = rsub.add_parser("init", help="print a commented rig-file template (the paper's rig)")
    i.add_argument("--out", metavar="FILE", help="write the template to FILE instead")
    i.add_argument("--force", action="store_true", help="with --out: replace an existing file")
    i.set_defaults(func=run_init)
    c = rsub.add_parser("check", help="validate a rig file and print what it resolves to")
    c.add_argument("file", metavar="FILE", help="rig file (TOML)")
    add_json_flag(c)
    c.set_defaults(func=run_check)
    m = rsub.add_parser(
        "measure-cloth",
        help="the unfolded area of a cloth laid flat facing the camera, from one session frame",
        description=(
            "Segment one frame of a session in which the cloth lies flat, facing the camera, "
            "and measure its area (per-pixel pinhole form, depth registered to colour): the "
            "value for the rig file's handkerchief.unfolded_area_m2."
        ),
    )
    m.add_argument("session", metavar="SESSION", help="session folder")
    m.add_argument("--frame", type=int, required=True, metavar="N", help="frame index")
    add_processing_options(m, simulate=False)
    add_json_flag(m)
    m.set_defaults(func=run_measure_cloth)


def run_init(args: argparse.Namespace) -> Result | None:
    from kerchief.capture.rig_template import rig_template
    from kerchief.fileio.atomic import atomic_write_text

    text = rig_template()
    if args.out is None:
        print(text, end="")
        return None
    out = Path(args.out)
    if out.exists() and not args.force:
        raise ConfigError(f"{out} exists; pass --force to replace it or choose another --out")
    atomic_write_text(out, text)
    return Result({"written": str(out)}, f"rig template written to {out}")


def run_check(args: argparse.Namespace) -> Result:
    from kerchief.capture.rig import Rig, rig_summary

    rig = Rig.load(args.file)  # every check the twin and the controller run
    data = rig_summary(rig)
    w, h = rig.wrist, rig.handkerchief
    protocol = f"own DBC {rig.can.dbc}" if rig.can.dbc else (
        f"ODrive CANSimple nodes {list(rig.can.motor_nodes)}, encoders {rig.can.encoder_frame_id:#x}"
    )  # fmt: skip
    text = "\n".join([
        f"{args.file}: valid rig {rig.name!r}",
        f"  camera {rig.camera.model} {rig.camera.width}x{rig.camera.height} @ {rig.camera.fps:g} fps",
        f"  CAN {rig.can.interface}:{rig.can.channel} at {rig.can.bitrate} bit/s, {protocol}",
        f"  wrist D {w.d_m * 1e3:g} mm, w {w.w_m * 1e3:g} mm, theta {w.theta_deg:g} deg, "
        f"spool {w.spool_radius_m * 1e3:g} mm, fingertip {w.fingertip_offset_m * 1e3:g} mm",
        f"  limits beta {w.beta_max_deg:g} deg, tendon {w.tendon_travel_m * 1e3:g} mm, motor "
        f"{w.motor_velocity_rev_s:g} rev/s, {w.motor_accel_rev_s2:g} rev/s^2; control {w.controller_hz:g} Hz",
        f"  cloth {h.shape}, tip radius {h.tip_radius_m:g} m, unfolded {rig.unfolded_area_m2():.4f} m^2"
        + ("" if h.unfolded_area_m2 is not None else " (the star's, from the tip radius)"),
    ])  # fmt: skip
    return Result(data, text)


def run_measure_cloth(args: argparse.Namespace) -> Result:
    from kerchief.stage.frame_area import measure_cloth

    data = measure_cloth(args.session, args.frame, options_from_args(args))
    text = (
        f"frame {data['frame']}: cloth {data['mask_px']} px, unfolded area "
        f"{data['unfolded_area_m2']:.4f} m^2 (valid depth {data['valid_depth_fraction'] * 100:.0f} %)"
        f"\nput it in the rig file: [handkerchief] unfolded_area_m2 = {data['unfolded_area_m2']:.5f}"
    )
    return Result(data, text)
