"""Options shared by several commands: how frames are measured, and progress output.

``process``, ``batch``, ``segment`` and ``live`` take the same measuring options, defined
once here, so a flag means the same thing (and is checked the same way) everywhere.
"""

from __future__ import annotations

import argparse

from kerchief.errors import ConfigError


def add_processing_options(p: argparse.ArgumentParser, *, simulate: bool = True) -> None:
    """The measuring options (``simulate``: also --no-sim, for commands that run the sim)."""
    g = p.add_argument_group("measuring options (the same for process, batch, segment, live)")
    g.add_argument(
        "--segmenter",
        choices=("classical", "sam2"),
        default="classical",
        help="classical (colour + depth, no weights; default) or sam2 (needs kerchief[sam2] "
        "and a checkpoint)",
    )
    g.add_argument(
        "--sam2-checkpoint", metavar="PT",
        help="with --segmenter sam2: path of a SAM-2 checkpoint (.pt), e.g. sam2.1_hiera_tiny.pt",
    )  # fmt: skip
    g.add_argument(
        "--sam2-config", metavar="NAME",
        help="with --segmenter sam2: config name inside the sam2 package "
        "(default configs/sam2.1/sam2.1_hiera_t.yaml)",
    )  # fmt: skip
    g.add_argument(
        "--sam2-image-size", type=int, metavar="PX",
        help="with --segmenter sam2: input size, a multiple of 32 (1024 as released; 256 on CPU)",
    )  # fmt: skip
    g.add_argument(
        "--sam2-device", default="auto", metavar="DEV",
        help="with --segmenter sam2: auto, cpu or cuda[:N] (does not change the masks)",
    )  # fmt: skip
    g.add_argument(
        "--prompt-box", metavar="X0,Y0,X1,Y1",
        help="first-frame box around the cloth, in colour-image pixels",
    )  # fmt: skip
    g.add_argument(
        "--prompt-point", action="append", default=[], metavar="X,Y",
        help="first-frame point on the cloth, in pixels (repeatable)",
    )  # fmt: skip
    g.add_argument(
        "--prompt-bg-point", action="append", default=[], metavar="X,Y",
        help="first-frame point NOT on the cloth, in pixels (repeatable)",
    )  # fmt: skip
    g.add_argument(
        "--area-form",
        choices=("median", "per_pixel"),
        default="per_pixel",
        help="area behind the unfolding ratio: per_pixel (sum Z_i^2/(fx fy), default) or the "
        "paper's median form N_px (Z/fx)(Z/fy); both areas are always in metrics.parquet",
    )
    g.add_argument(
        "--no-register-depth", action="store_true",
        help="measure raw depth on colour pixels instead of registering depth to the colour "
        "camera first (wrong on a D435; only to see what registration is worth)",
    )  # fmt: skip
    if simulate:
        g.add_argument("--no-sim", action="store_true", help="skip the simulator comparison")
    g.add_argument(
        "--seed", type=int, default=0, help="seed of the simulator and segmenter (0..2^31-1)"
    )
    g.add_argument(
        "--wrist-wait-ms", type=float, default=150.0, metavar="MS",
        help="how long after a frame's exposure the CAN samples around it may come; live waits "
        "this long for them, later ones count as never come (row flag wrist_late; default 150)",
    )  # fmt: skip
    if simulate:
        g.add_argument(
            "--sim-params", metavar="FIT.json",
            help="compare against a fitted model (`kerchief sim fit`'s fit.json) instead of "
            "the reference scene",
        )  # fmt: skip


def options_from_args(args: argparse.Namespace):
    """The :class:`~kerchief.stage.options.ProcessOptions` the parsed flags describe."""
    from kerchief.stage.options import ProcessOptions

    sam2_flags = [f for f in ("sam2_checkpoint", "sam2_config", "sam2_image_size")
                  if getattr(args, f, None) is not None]  # fmt: skip
    if args.segmenter != "sam2" and sam2_flags:
        flag = "--" + sam2_flags[0].replace("_", "-")
        raise ConfigError(f"{flag} is only used with --segmenter sam2")
    return ProcessOptions(
        segmenter=args.segmenter,
        sam2_checkpoint=args.sam2_checkpoint,
        sam2_config=args.sam2_config,
        sam2_image_size=args.sam2_image_size,
        prompt_box=args.prompt_box,
        prompt_points=tuple(args.prompt_point),
        prompt_bg_points=tuple(args.prompt_bg_point),
        area_form=args.area_form,
        register_depth=not args.no_register_depth,
        simulate=not getattr(args, "no_sim", False),
        seed=args.seed,
        sim_params=getattr(args, "sim_params", None),
        wrist_wait_ms=args.wrist_wait_ms,
    )


def add_quiet_flag(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress on stderr (``--json`` implies it). The one way, everywhere."""
    p.add_argument(
        "--quiet",
        "-q",
        action="store_true",
        help="no progress output on stderr (--json implies it)",
    )


def show_progress(args: argparse.Namespace) -> bool:
    return not (getattr(args, "quiet", False) or getattr(args, "json", False))


def add_max_pair_gap_flag(p: argparse.ArgumentParser) -> None:
    """``--max-pair-gap-ms``: how far apart a colour and a depth frame may pair."""
    p.add_argument(
        "--max-pair-gap-ms",
        type=float,
        default=None,
        metavar="MS",
        help="pair colour and depth frames at most this far apart "
        "(default: half the slower stream's frame period)",
    )


def add_rig_options(p: argparse.ArgumentParser) -> None:
    """``--rig FILE`` and the flags that override single rig fields (recorded as overrides)."""
    g = p.add_argument_group("rig (see `kerchief rig init`)")
    g.add_argument(
        "--rig", metavar="FILE",
        help="rig file (TOML): camera, CAN protocol, wrist geometry and cloth, stored in the session",
    )  # fmt: skip
    g.add_argument(
        "--unfolded-area-m2", type=float, metavar="M2",
        help="the cloth's fully unfolded area (overrides the rig's handkerchief.unfolded_area_m2)",
    )  # fmt: skip
    g.add_argument(
        "--protocol", metavar="FILE.json",
        help='CAN protocol {"dbc": PATH, "signals": {ROLE: {"message", "signal", ...}}} '
        "(overrides the rig's can.dbc and can.signals)",
    )  # fmt: skip


def rig_from_args(args: argparse.Namespace):
    """(rig, folder its paths are relative to) from --rig and the override flags; None when
    none of them is given."""
    from pathlib import Path

    from kerchief.capture.rig import Rig, check_storable, load_rig, with_overrides
    from kerchief.fileio.safe_io import escaped, parse_json, read_input

    if args.rig is None and args.unfolded_area_m2 is None and args.protocol is None:
        return None
    rig, base = load_rig(args.rig) if args.rig is not None else (Rig(), None)
    fields: dict = {"handkerchief.unfolded_area_m2": args.unfolded_area_m2}
    if args.protocol is not None:
        path = Path(args.protocol)
        data = parse_json(read_input(path, "protocol file"), f"--protocol {escaped(str(path))}")
        if not isinstance(data, dict) or "dbc" not in data or "signals" not in data:
            raise ConfigError(f'--protocol {path}: needs "dbc" and "signals" (see docs/rig.md)')
        dbc = Path(str(data["dbc"]))
        fields["can.dbc"] = str(dbc if dbc.is_absolute() else (path.parent / dbc).resolve())
        fields["can.signals"] = data["signals"]
    rig = with_overrides(rig, **fields)
    check_storable(rig, "--rig" if args.rig is None else args.rig)
    from kerchief.control.protocol import WristProtocol

    WristProtocol(rig.protocol_config(base))  # a bad protocol fails before recording
    return rig, base
