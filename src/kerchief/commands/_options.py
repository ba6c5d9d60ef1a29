"""Options shared by several commands: how frames are measured, and progress output.

``process``, ``batch``, ``segment`` and ``live`` take the same measuring options, defined
once here, so a flag means the same thing (and is checked the same way) everywhere.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from kerchief.errors import ConfigError
from kerchief.metrics.series import T90_MIN_HOLD_S


@dataclass(frozen=True)
class MeasuringFlag:
    """One measuring flag and the :class:`~kerchief.stage.options.ProcessOptions` field it
    sets: ``to_option`` turns the parsed value into the field's value."""

    option: str
    flag: str
    kwargs: dict
    to_option: Callable[[Any], Any] = field(default=lambda v: v)
    sim_only: bool = False  # only on commands that run the simulator

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


_SAM2 = "with --segmenter sam2: "
MEASURING_FLAGS = (
    MeasuringFlag("segmenter", "--segmenter", dict(
        choices=("classical", "sam2"), default="classical",
        help="classical (colour + depth, no weights; default) or sam2 (needs kerchief[sam2] "
        "and a checkpoint)")),
    MeasuringFlag("sam2_checkpoint", "--sam2-checkpoint", dict(
        metavar="PT", help=_SAM2 + "path of a SAM-2 checkpoint (.pt), e.g. sam2.1_hiera_tiny.pt")),
    MeasuringFlag("sam2_config", "--sam2-config", dict(
        metavar="NAME", help=_SAM2 + "config name inside the sam2 package "
        "(default configs/sam2.1/sam2.1_hiera_t.yaml)")),
    MeasuringFlag("sam2_image_size", "--sam2-image-size", dict(
        type=int, metavar="PX",
        help=_SAM2 + "input size, a multiple of 32 (default 1024 as released; 256 on CPU)")),
    MeasuringFlag("sam2_device", "--sam2-device", dict(
        metavar="DEV", help=_SAM2 + "auto, cpu or cuda[:N] (default auto; does not change "
        "the masks)")),
    MeasuringFlag("prompt_box", "--prompt-box", dict(
        metavar="X0,Y0,X1,Y1", help="first-frame box around the cloth, in colour-image pixels")),
    MeasuringFlag("prompt_points", "--prompt-point", dict(
        action="append", default=[], metavar="X,Y",
        help="first-frame point on the cloth, in pixels (repeatable)"), tuple),
    MeasuringFlag("prompt_bg_points", "--prompt-bg-point", dict(
        action="append", default=[], metavar="X,Y",
        help="first-frame point NOT on the cloth, in pixels (repeatable)"), tuple),
    MeasuringFlag("area_form", "--area-form", dict(
        choices=("median", "per_pixel"), default="per_pixel",
        help="area behind the unfolding ratio: per_pixel (sum Z_i^2/(fx fy), default) or the "
        "paper's median form N_px (Z/fx)(Z/fy); both areas are always in metrics.parquet")),
    MeasuringFlag("register_depth", "--no-register-depth", dict(
        action="store_true",
        help="measure raw depth on colour pixels instead of registering depth to the colour "
        "camera first (wrong on a D435; only to see what registration is worth)"),
        lambda v: not v),
    MeasuringFlag("simulate", "--no-sim", dict(
        action="store_true", help="skip the simulator comparison"), lambda v: not v, True),
    MeasuringFlag("seed", "--seed", dict(
        type=int, default=0, help="seed of the simulator and segmenter (0..2^31-1, default 0)")),
    MeasuringFlag("wrist_wait_ms", "--wrist-wait-ms", dict(
        type=float, default=150.0, metavar="MS",
        help="how long after a frame's exposure the CAN samples around it may come; live waits "
        "this long for them, later ones count as never come (row flag wrist_late; default 150)")),
    MeasuringFlag("sim_params", "--sim-params", dict(
        metavar="FIT.json", help="compare against a fitted model (`kerchief sim fit`'s "
        "fit.json) instead of the reference scene"), sim_only=True),
)  # fmt: skip


def add_processing_options(p: argparse.ArgumentParser, *, simulate: bool = True) -> None:
    """The measuring options, one flag per ProcessOptions field (``simulate``: also the
    simulator's, for commands that run it)."""
    g = p.add_argument_group("measuring options (the same for process, batch, segment, live)")
    for f in MEASURING_FLAGS:
        if simulate or not f.sim_only:
            g.add_argument(f.flag, **f.kwargs)


def options_from_args(args: argparse.Namespace):
    """The :class:`~kerchief.stage.options.ProcessOptions` the parsed flags describe; a
    field whose flag the command lacks keeps its default."""
    from kerchief.stage.options import ProcessOptions

    sam2_flags = [f.flag for f in MEASURING_FLAGS
                  if f.option.startswith("sam2_") and getattr(args, f.dest, None) is not None]  # fmt: skip
    if args.segmenter != "sam2" and sam2_flags:
        raise ConfigError(f"{sam2_flags[0]} is only used with --segmenter sam2")
    values = {f.option: f.to_option(getattr(args, f.dest)) for f in MEASURING_FLAGS
              if hasattr(args, f.dest)}  # fmt: skip
    if hasattr(args, "t90_min_hold_s"):  # process and batch: the commands with a summary
        values["t90_min_hold_s"] = args.t90_min_hold_s
    return ProcessOptions(**{k: v for k, v in values.items() if v is not None})


def check_address(args: argparse.Namespace) -> None:
    """``--address`` (a Ray cluster) only goes with ``--executor ray``."""
    if getattr(args, "address", None) is not None and args.executor != "ray":
        raise ConfigError("--address needs --executor ray")


def add_t90_flag(p: argparse.ArgumentParser) -> None:
    """``--t90-min-hold-s``: for the commands that write a session summary."""
    p.add_argument(
        "--t90-min-hold-s", type=float, default=T90_MIN_HOLD_S, metavar="S",
        help="t90 counts once 90 %% has then held this long to the end of the recording; "
        "otherwise it is 'not reached' (null, with the reason; default %(default)s)",
    )  # fmt: skip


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
    """The loaded :class:`~kerchief.capture.rig.Rig` --rig and the override flags describe
    (parsed once: the DBC read, the limits checked); None when none of them is given."""
    from pathlib import Path

    from kerchief.capture.rig import Rig
    from kerchief.fileio.safe_io import escaped, parse_json, read_input

    if args.rig is None and args.unfolded_area_m2 is None and args.protocol is None:
        return None
    rig = Rig.load(args.rig) if args.rig is not None else Rig()
    fields: dict = {"handkerchief.unfolded_area_m2": args.unfolded_area_m2}
    if args.protocol is not None:
        path = Path(args.protocol)
        data = parse_json(read_input(path, "protocol file"), f"--protocol {escaped(str(path))}")
        if not isinstance(data, dict) or "dbc" not in data or "signals" not in data:
            raise ConfigError(f'--protocol {path}: needs "dbc" and "signals" (see docs/rig.md)')
        dbc = Path(str(data["dbc"]))
        fields["can.dbc"] = str(dbc if dbc.is_absolute() else (path.parent / dbc).resolve())
        fields["can.signals"] = data["signals"]
    if all(v is None for v in fields.values()):
        return rig
    rig = rig.with_overrides(**fields)  # a bad protocol fails here, before recording
    rig.check_storable()
    return rig
