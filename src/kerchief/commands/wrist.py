"""``kerchief wrist design|fk|tendons|run``: the wrist's model and its controller."""

from __future__ import annotations

import argparse
import math

from kerchief.commands import Result, add_json_flag, add_renamed_flag, add_strategy_flags
from kerchief.commands._numbers import ANGLE_DEG, LENGTH_MM, SEED, duration_s, float_in, int_in
from kerchief.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "wrist",
        help="wrist kinematics, anti-parallelogram design, controller runs",
        description="The tendon-driven wrist: design, kinematics and the hierarchical controller.",
    )
    wsub = p.add_subparsers(dest="wrist_command", metavar="WRIST_COMMAND", required=True)

    d = wsub.add_parser("design", help="rolling radius r(psi) of the anti-parallelogram (eq. 3)")
    d.add_argument("--ho-mm", type=LENGTH_MM, default=8.0, help="h_o [mm] (default 8, the paper's)")
    d.add_argument(
        "--wc-mm", type=LENGTH_MM, default=35.0, help="w_c [mm] (default 35, the paper's)"
    )
    d.add_argument(
        "--hc-mm", type=LENGTH_MM, default=47.0, help="h_c [mm] (default 47, the paper's)"
    )
    d.add_argument(
        "--psi-max-deg", type=float_in(0.0, 90.0, lo_open=True), default=45.0,
        help="range of psi [deg] (default 45)",
    )  # fmt: skip
    d.add_argument(
        "--points", type=int_in(2, 100_000), default=46, help="number of psi samples (default 46)"
    )
    d.add_argument(
        "--optimise-radius-mm",
        type=LENGTH_MM,
        default=None,
        help="instead: pick (h_o, w_c, h_c) for this rolling radius r(0)",
    )
    d.add_argument(
        "--max-length-to-width",
        type=float_in(0.0, 100.0, lo_open=True),
        default=1.34,
        help="h_c / w_c bound for --optimise-radius-mm (default 1.34)",
    )
    add_json_flag(d)
    d.set_defaults(func=run_design)

    f = wsub.add_parser("fk", help="forward kinematics: base-to-end 4x4 transform")
    f.add_argument("--alpha-deg", type=ANGLE_DEG, required=True, help="bending-plane angle [deg]")
    f.add_argument("--beta-deg", type=ANGLE_DEG, required=True, help="bend [deg]")
    f.add_argument(
        "--d-mm", type=LENGTH_MM, default=63.0, help="rolling-centre distance D [mm] (default 63)"
    )
    add_json_flag(f)
    f.set_defaults(func=run_fk)

    t = wsub.add_parser(
        "tendons",
        help="tendon displacements from (alpha, beta), or (alpha, beta) from them",
        description="Give --alpha-deg and --beta-deg, or --l-r-mm and --l-p-mm.",
    )
    t.add_argument(
        "--alpha-deg", type=ANGLE_DEG, help="bending-plane angle [deg] (with --beta-deg)"
    )
    t.add_argument("--beta-deg", type=ANGLE_DEG, help="bend [deg] (with --alpha-deg)")
    t.add_argument(
        "--l-r-mm", type=float_in(-10_000.0, 10_000.0), help="tendon displacement l_r [mm]"
    )
    t.add_argument(
        "--l-p-mm", type=float_in(-10_000.0, 10_000.0), help="tendon displacement l_p [mm]"
    )
    t.add_argument(
        "--w-mm", type=LENGTH_MM, default=35.0, help="tendon tunnel width w [mm] (default 35)"
    )
    t.add_argument(
        "--theta-deg", type=ANGLE_DEG, default=45.0, help="tunnel angle theta [deg] (default 45)"
    )
    add_json_flag(t)
    t.set_defaults(func=run_tendons)

    r = wsub.add_parser(
        "run",
        help="run the controller against the simulated wrist over a CAN bus",
        description=(
            "Run the hierarchical controller against the simulated wrist on a python-can "
            "virtual bus in simulated time; optionally log all traffic (.blf, .asc, ...)."
        ),
    )
    add_strategy_flags(r, extra=("axis-sweep",))
    add_renamed_flag(r, "--param", "a strategy parameter is --strategy-param NAME=VALUE", 1)
    r.add_argument(
        "--duration-s", type=duration_s(3600.0), default=5.0, help="simulated seconds (default 5)"
    )
    r.add_argument(
        "--bus", default="virtual", choices=["virtual"], help="CAN bus interface (default virtual)"
    )
    r.add_argument("--log", default=None, help="write all CAN traffic here (.blf, .asc, ...)")
    r.add_argument(
        "--seed", type=SEED, default=0, help="seed of the simulated wrist's noise (default 0)"
    )
    r.add_argument(
        "--rate-hz",
        type=float_in(0.0, 10_000.0, lo_open=True),
        default=500.0,
        help="control rate [Hz] (default 500)",
    )
    r.add_argument(
        "--motor-nodes", default="1,2", help="ODrive node ids of motor 1 and 2 (default 1,2)"
    )
    add_json_flag(r)
    r.set_defaults(func=run_run)


def run_design(args: argparse.Namespace) -> Result:
    from kerchief.control.design import optimise_design, rolling_profile

    if args.optimise_radius_mm is not None:
        c = optimise_design(args.optimise_radius_mm, args.max_length_to_width, args.psi_max_deg)
        data = {
            "ho_mm": c.ho_mm,
            "wc_mm": c.wc_mm,
            "hc_mm": c.hc_mm,
            "length_to_width": c.length_to_width,
            "rolling_radius_mm": c.rolling_radius_mm,
            "max_deviation_mm": c.max_deviation_mm,
        }
        text = (
            f"h_o = {c.ho_mm:.2f} mm, w_c = {c.wc_mm:.2f} mm, h_c = {c.hc_mm:.2f} mm "
            f"(h_c/w_c = {c.length_to_width:.2f}); max deviation {c.max_deviation_mm:.3f} mm"
        )
        return Result(data, text)
    prof = rolling_profile(args.ho_mm, args.wc_mm, args.hc_mm, args.psi_max_deg, args.points)
    data = {
        "psi_deg": prof.psi_deg.tolist(),
        "r_mm": prof.r_mm.tolist(),
        "max_deviation_mm": prof.max_deviation_mm,
    }
    text = (
        f"r(0) = {prof.r_mm[0]:.3f} mm, r({prof.psi_deg[-1]:.0f} deg) = {prof.r_mm[-1]:.3f} mm, "
        f"max deviation {prof.max_deviation_mm:.3f} mm"
    )
    return Result(data, text)


def run_fk(args: argparse.Namespace) -> Result:
    from kerchief.control.kinematics import forward_kinematics

    if not (math.isfinite(args.d_mm) and args.d_mm > 0):
        raise ConfigError(f"--d-mm must be positive, got {args.d_mm}")
    for name in ("alpha_deg", "beta_deg"):
        if not math.isfinite(getattr(args, name)):
            raise ConfigError(f"--{name.replace('_', '-')} must be a finite number")
    h = forward_kinematics(math.radians(args.alpha_deg), math.radians(args.beta_deg), args.d_mm)
    rows = "\n".join(" ".join(f"{v:10.5f}" for v in row) for row in h)
    return Result({"H": h.tolist(), "units": "translation in mm"}, rows)


def run_tendons(args: argparse.Namespace) -> Result:
    from kerchief.control.kinematics import joint_angles_from_tendons, tendon_displacements_m
    from kerchief.types import WristGeometry

    geometry = WristGeometry(w_m=args.w_mm / 1e3, theta_rad=math.radians(args.theta_deg))
    forward = args.alpha_deg is not None or args.beta_deg is not None
    inverse = args.l_r_mm is not None or args.l_p_mm is not None
    if forward == inverse:
        raise ConfigError("give either --alpha-deg and --beta-deg, or --l-r-mm and --l-p-mm")
    if forward:
        if args.alpha_deg is None or args.beta_deg is None:
            raise ConfigError("both --alpha-deg and --beta-deg are needed")
        l_r, l_p = tendon_displacements_m(
            math.radians(args.alpha_deg), math.radians(args.beta_deg), geometry
        )
        data = {"l_r_mm": float(l_r) * 1e3, "l_p_mm": float(l_p) * 1e3}
        return Result(data, f"l_r = {data['l_r_mm']:.4f} mm, l_p = {data['l_p_mm']:.4f} mm")
    if args.l_r_mm is None or args.l_p_mm is None:
        raise ConfigError("both --l-r-mm and --l-p-mm are needed")
    alpha, beta = joint_angles_from_tendons(args.l_r_mm / 1e3, args.l_p_mm / 1e3, geometry)
    data = {"alpha_deg": math.degrees(float(alpha)), "beta_deg": math.degrees(float(beta))}
    return Result(data, f"alpha = {data['alpha_deg']:.4f} deg, beta = {data['beta_deg']:.4f} deg")


def _parse_params(items: list[str]) -> dict[str, float]:
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"--strategy-param wants NAME=VALUE, got {item!r}")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--strategy-param {name}: {value!r} is not a number") from None
    return params


def _parse_nodes(text: str) -> tuple[int, int]:
    try:
        nodes = tuple(int(x, 0) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"--motor-nodes wants two integers like 1,2, got {text!r}") from None
    if len(nodes) != 2:
        raise ConfigError(f"--motor-nodes wants two node ids, got {text!r}")
    return nodes


def run_run(args: argparse.Namespace) -> Result:
    from kerchief.control.axis_sweep import make_wrist_strategy
    from kerchief.control.closed_loop import run_closed_loop
    from kerchief.control.controller import ControllerConfig
    from kerchief.control.protocol import ProtocolConfig
    from kerchief.errors import SafetyStop

    strategy = make_wrist_strategy(args.strategy, **_parse_params(args.strategy_param))
    protocol = ProtocolConfig.cansimple(_parse_nodes(args.motor_nodes))
    result = run_closed_loop(
        strategy,
        args.duration_s,
        controller_config=ControllerConfig(rate_hz=args.rate_hz),
        protocol_config=protocol,
        seed=args.seed,
        log_path=args.log,
    )
    if result.safety_stop:
        where = f" (traffic so far is in {args.log})" if args.log else ""
        raise SafetyStop(result.safety_stop + where)
    data = {"strategy": strategy.to_dict(), **result.summary()}
    text = (
        f"{args.strategy}: {result.commands_sent} commands, {result.encoder_frames} encoder "
        f"frames, {result.clamped} clamped; fingertip RMSE {result.tracking_rmse_mm:.3f} mm, "
        f"R^2 {result.tracking_r2:.4f}"
    )
    if result.switched_to_low_level_s is not None:
        text += f"; low level from t = {result.switched_to_low_level_s:.2f} s"
    return Result(data, text)
