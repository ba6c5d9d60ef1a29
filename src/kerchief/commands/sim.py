"""``kerchief sim run|strategies|sweep|bench|fit``: the particle-spring handkerchief simulator."""

from __future__ import annotations

import argparse
from pathlib import Path

from kerchief.commands import (
    Result,
    add_json_flag,
    add_renamed_flag,
    add_sim_param_flag,
    add_strategy_flags,
)
from kerchief.commands._numbers import SEED, duration_s, float_in, int_in
from kerchief.commands._options import add_quiet_flag, check_address, show_progress
from kerchief.errors import ConfigError
from kerchief.fileio.safe_io import escaped


def _fmt(value: object) -> str:
    if value is None:
        return "not reached"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _add_common(p: argparse.ArgumentParser) -> None:
    add_sim_param_flag(p)
    add_json_flag(p)


# simulated seconds: the paper spins for 10-20 s; memory grows with the duration
MAX_SIM_S = 600.0


def register(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("sim", help="particle-spring handkerchief simulator", description=__doc__)
    ssub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)

    p = ssub.add_parser("run", help="simulate one strategy", description="Simulate one strategy.")
    add_strategy_flags(p)
    p.add_argument(
        "--duration-s", type=duration_s(MAX_SIM_S), default=10.0,
        help=f"simulated seconds (default 10, at most {MAX_SIM_S:g})",
    )  # fmt: skip
    p.add_argument("--seed", type=SEED, default=0, help="seed of the rollout's noise (default 0)")
    p.add_argument(
        "--record-hz", type=float_in(0.0, 1000.0, lo_open=True), default=120.0,
        help="samples per simulated second in the trajectory (default 120)",
    )  # fmt: skip
    p.add_argument(
        "--out", metavar="FILE",
        help="write the trajectory table (.parquet or .csv; default: none, summary only)",
    )  # fmt: skip
    _add_common(p)
    p.set_defaults(func=cmd_run)

    p = ssub.add_parser(
        "strategies",
        help="compare the three initiation strategies",
        description="Re-measure the paper's strategy comparison: unfolding, t90, steady time, "
        "Floquet multipliers of the converged orbit and the finite-time Jacobian radius.",
    )
    p.add_argument(
        "--seeds", type=int_in(0, 1000), default=0,
        help="noisy rollouts per strategy (default 0: the noiseless one only)",
    )  # fmt: skip
    p.add_argument(
        "--duration-s", type=duration_s(MAX_SIM_S), default=20.0,
        help=f"simulated seconds (default 20, at most {MAX_SIM_S:g})",
    )  # fmt: skip
    _add_common(p)
    p.set_defaults(func=cmd_strategies)

    p = ssub.add_parser(
        "sweep",
        help="sweep a grid of parameters",
        description="Run every combination of --grid values (sim parameters, or strategy."
        "<field> for the strategy) and write a table.",
    )
    add_strategy_flags(p)
    p.add_argument(
        "--grid", action="append", metavar="NAME=V1,V2,...", required=True,
        help="values of a sim parameter, or strategy.<field>, to sweep (repeatable; required)",
    )  # fmt: skip
    p.add_argument(
        "--duration-s", type=duration_s(MAX_SIM_S), default=20.0,
        help=f"simulated seconds per point (default 20, at most {MAX_SIM_S:g})",
    )  # fmt: skip
    p.add_argument(
        "--seeds", type=int_in(0, 1000), default=0,
        help="noisy rollouts per grid point (default 0: the noiseless one only)",
    )  # fmt: skip
    p.add_argument("--no-floquet", action="store_true", help="skip the Newton/Floquet analysis")
    p.add_argument(
        "--out", metavar="FILE", help="table file (.csv or .parquet; default: none, print only)"
    )
    add_quiet_flag(p)
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="run points here (default) or as Ray tasks (needs kerchief[ray]; see docs/ray.md)",
    )
    p.add_argument(
        "--address",
        help="Ray cluster address (auto: the running cluster; none: a local one; default: "
        "Ray's own choice)",
    )
    _add_common(p)
    p.set_defaults(func=cmd_sweep)

    p = ssub.add_parser(
        "bench", help="time the simulator paths side by side",
        description="Time the simulator paths (NumPy, Numba, Warp where present) side by side.",
    )  # fmt: skip
    add_json_flag(p)
    p.set_defaults(func=cmd_bench)

    p = ssub.add_parser(
        "fit",
        help="identify sim parameters from processed sessions",
        description="Fit SimParams fields to the measured unfolding of processed sessions, each "
        "replayed on its own recorded commands (seeded ensemble median, usable frames). "
        "Writes DIR/fit.json (values, bootstrap intervals, per-session errors) and "
        "DIR/report.html; use the fit with `kerchief process --sim-params DIR/fit.json`.",
    )
    p.add_argument("sessions", nargs="+", metavar="SESSION", help="processed session folders")
    p.add_argument(
        "--fit-param", required=True, action="append", metavar="NAME[=LO:HI],...",
        help="sim parameters to fit, repeatable, e.g. gamma_per_s=0.5:4,k_compression_n_m "
        "(required; default ranges: docs/sim.md)",
    )  # fmt: skip
    add_renamed_flag(p, "--params", "the fields to fit are --fit-param NAME[=LO:HI],...", 1)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for fit.json, report.html")
    p.add_argument(
        "--holdout", type=int_in(0, 100_000), default=0, metavar="K",
        help="leave the last K sessions out of the fit and report their error (default 0)",
    )  # fmt: skip
    p.add_argument(
        "--bootstrap", type=int_in(0, 1000), default=20,
        help="joint bootstrap replicates over sessions, each refitting every parameter and the "
        "gain, 0..1000 (default 20; identical resamples are refitted once)",
    )  # fmt: skip
    p.add_argument(
        "--generations", type=int_in(1, 10_000), default=40,
        help="CMA-ES generations at most, 1..10000 (default 40; the search stops earlier once "
        "a generation's candidates agree to 0.1 %% of each range); progress shows the time left",
    )  # fmt: skip
    p.add_argument(
        "--ensemble", type=int_in(1, 1000), default=None,
        help="rollouts per prediction, 1..1000 (default 8)",
    )  # fmt: skip
    p.add_argument("--seed", type=SEED, default=0, help="seed of the fit (default 0)")
    p.add_argument(
        "--drive", choices=("auto", "measured", "commanded"), default="auto",
        help="the fingertip path replayed: measured (what the joint encoders read: the path the "
        "cloth followed, apart from the wrist's tracking error), commanded (the recorded "
        "commands) or auto (default: measured whenever the log has encoder readings, else "
        "commanded; fit.json says which)",
    )  # fmt: skip
    p.add_argument(
        "--gain", action=argparse.BooleanOptionalAction, default=True,
        help="fit a measurement gain (measured ~ g x simulated) as a nuisance parameter: the "
        "error of the cloth's unfolded reference area and of the camera's area (default: on; "
        "--no-gain holds g = 1)",
    )  # fmt: skip
    add_sim_param_flag(
        p, help="hold a sim parameter at this value during the fit, repeatable "
        "(default: the reference scene's values)",
    )  # fmt: skip
    p.add_argument(
        "--executor", choices=("local", "ray"), default="local",
        help="run the rollouts here (default) or as Ray tasks (needs kerchief[ray])",
    )  # fmt: skip
    p.add_argument(
        "--address", help="Ray cluster address (with --executor ray; default: Ray's own choice)"
    )
    add_quiet_flag(p)
    add_json_flag(p)
    p.set_defaults(func=cmd_fit)


def cmd_run(args: argparse.Namespace) -> Result:
    from kerchief.modelling.runs import build_params, parse_assignments, run_strategy

    params = build_params(parse_assignments(args.sim_param, "--sim-param"))
    out = run_strategy(
        args.strategy,
        strategy_params=parse_assignments(args.strategy_param, "--strategy-param"),
        params=params,
        duration_s=args.duration_s,
        seed=args.seed,
        record_hz=args.record_hz,
        out=args.out,
    )
    text = (
        f"{args.strategy}: final unfolding {_fmt(out['final_unfolding'])}, "
        f"t90 {_fmt(out['t90_s'])} s, steady {_fmt(out['t_steady_s'])} s"
    )
    return Result(out, text)


def cmd_strategies(args: argparse.Namespace) -> Result:
    from kerchief.modelling.runs import build_params, compare_strategies, parse_assignments

    if args.seeds < 0:
        raise ConfigError(f"--seeds must be >= 0, got {args.seeds}")
    out = compare_strategies(
        build_params(parse_assignments(args.sim_param, "--sim-param")),
        seeds=args.seeds,
        duration_s=args.duration_s,
    )
    lines = [
        "strategy  unfolding  t90_s  steady_s  periodic  floquet_max|.|  residual  ftj_radius  noisy_ok"
    ]
    for r in out["strategies"]:
        lines.append(
            f"{r['name']:<9} {_fmt(r['final_unfolding']):>9}  {_fmt(r['t90_s']):>5}  "
            f"{_fmt(r['t_steady_s']):>8}  {r['periodic']!s:>8}  {_fmt(r['floquet_max_abs']):>14}  "
            f"{_fmt(r['newton_residual']):>8}  {_fmt(r['finite_time_jacobian_radius']):>10}  "
            f"{_fmt(r['noisy_success_rate']):>8}"
        )
    return Result(out, "\n".join(lines))


def cmd_sweep(args: argparse.Namespace) -> Result:
    from kerchief.modelling.runs import build_params, parse_assignments, sweep

    check_address(args)
    grid = {
        k: [s for s in v.split(",") if s] for k, v in parse_assignments(args.grid, "--grid").items()
    }
    out = sweep(
        grid,
        strategy=args.strategy,
        strategy_params=parse_assignments(args.strategy_param, "--strategy-param"),
        params=build_params(parse_assignments(args.sim_param, "--sim-param")),
        duration_s=args.duration_s,
        seeds=args.seeds,
        floquet=not args.no_floquet,
        out=args.out,
        progress=show_progress(args),
        executor=args.executor,
        address=args.address,
    )
    keys = list(grid)
    lines = [
        " ".join(f"{k}={r[k]}" for k in keys)
        + f"  unfolding {_fmt(r['final_unfolding'])}  t90 {_fmt(r['t90_s'])}"
        + (f"  floquet {_fmt(r.get('floquet_max_abs'))}" if "floquet_max_abs" in r else "")
        for r in out["rows"]
    ]
    return Result(out, "\n".join(lines))


def cmd_bench(args: argparse.Namespace) -> Result:
    from kerchief.modelling.runs import bench

    out = bench()
    text = "\n".join(f"{k}: {_fmt(v)}" for k, v in out.items() if k != "notes")
    return Result(out, text)


def cmd_fit(args: argparse.Namespace) -> Result:
    from kerchief.modelling.fit import fit_sessions, parse_param_specs
    from kerchief.modelling.fit_output import write_fit
    from kerchief.modelling.runs import build_params, parse_assignments
    from kerchief.stage.simulate import SIM_ENSEMBLE

    check_address(args)
    ensemble = SIM_ENSEMBLE if args.ensemble is None else args.ensemble
    if ensemble < 1:
        raise ConfigError(f"--ensemble must be >= 1, got {args.ensemble}")
    overrides = parse_assignments(args.sim_param, "--sim-param")
    fixed_params = build_params(overrides)
    fixed = {k: getattr(fixed_params, k) for k in overrides}
    specs = parse_param_specs(args.fit_param, fixed_params)
    clash = sorted({s.name for s in specs} & set(fixed))
    if clash:
        raise ConfigError(f"{clash[0]} is both fitted (--fit-param) and held (--sim-param)")
    out_dir = Path(args.out)
    if out_dir.exists() and not out_dir.is_dir():  # found now, not after the whole fit
        raise ConfigError(f"--out {escaped(args.out)} is a file, not a folder; choose a folder")
    say = None
    if show_progress(args):
        import sys

        def say(text: str) -> None:
            print(f"sim fit: {text}", file=sys.stderr, flush=True)

    result, problem, before, after = fit_sessions(
        args.sessions, specs, fixed=fixed, holdout=args.holdout, bootstrap=args.bootstrap,
        generations=args.generations, ensemble=ensemble, seed=args.seed, fit_gain=args.gain,
        drive=args.drive,
        executor=args.executor, address=args.address, progress=say,
    )  # fmt: skip
    result["out"] = write_fit(args.out, result, problem, before, after)
    lines = [
        f"{name} = {p['value']:.4g}  [{p['interval'][0]:.4g}, {p['interval'][1]:.4g}]"
        for name, p in result["params"].items()
    ]
    for name, c in result["identifiability"].items():
        if not c["identified"]:
            lines.append(f"{name}: not identified ({', '.join(c['reasons'])}); interval = range")
    if result["measurement_gain"]:
        g = result["measurement_gain"]
        lines.append(
            f"measurement gain (nuisance) = {g['value']:.4g}  "
            f"[{g['interval'][0]:.4g}, {g['interval'][1]:.4g}]"
        )
    lines.append(f"drive: {result['drive']}; intervals from {args.bootstrap} resamples")
    lines.append(
        f"RMSE {result['objective_before']:.4f} -> {result['objective_after']:.4f} "
        f"over {sum(s['role'] == 'fit' for s in result['sessions'])} sessions"
    )
    if result["holdout"]:
        h = result["holdout"]
        lines.append(f"held out: RMSE {h['rmse_before']:.4f} -> {h['rmse_after']:.4f}")
    lines.append(f"wrote {result['out']['fit']} and {result['out']['report']}")
    return Result(result, "\n".join(lines))
