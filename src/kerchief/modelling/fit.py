"""``kerchief sim fit``: identify SimParams fields from processed sessions' measured unfolding.

Each session is replayed on its own recorded commands through the pipeline's replay
(:func:`kerchief.stage.prepare.commanded_path` -> :func:`kerchief.stage.simulate.
predict_recorded`, the seeded ensemble median), compared on its usable frames (finite
unfolding, no unusable flag). The objective is the mean over sessions of each session's mean
squared error (every session weighs the same); it is reported as its root (an RMSE).
CMA-ES (the ``cmaes`` package, :mod:`kerchief.modelling.fit_search`) searches the chosen
fields in [0, 1]-scaled coordinates (logarithmic for positive ranges); a whole generation
is one batch of rollouts (or one Ray task per candidate). Intervals: a bootstrap over sessions, each replicate refitted from the
optimum. ``holdout`` sessions are left out of the fit and only scored.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.errors import ConfigError, DataError
from kerchief.fileio.safe_io import check_regular, confined
from kerchief.modelling.fit_search import (
    cma_search,
    local_evaluator,
    objective,
    ray_evaluator,
    rmse,
    session_mse,
)
from kerchief.modelling.fit_space import ParamSpec, parse_param_specs
from kerchief.sim import SampledDrive, SimParams
from kerchief.stage.options import ProcessOptions
from kerchief.stage.simulate import SIM_ENSEMBLE, at_frames, predict_recorded, recorded_drive

__all__ = ["ParamSpec", "Problem", "fit_sessions", "load_fit_session", "parse_param_specs"]

GENERATIONS = 40
BOOTSTRAP = 20
BOOT_SIGMA = 0.15  # start step of a bootstrap refit, in scaled coordinates: room to move
UNUSABLE_FLAGS = ("empty_mask", "no_valid_depth")  # as pipeline.process: no usable area


@dataclass
class FitSession:
    """One processed session as the fit sees it: its drive and its usable measurements."""

    path: str
    drive: SampledDrive
    t0_ns: int
    frame_t_ns: np.ndarray
    measured: np.ndarray
    base: SimParams
    drive_kind: str = "commanded"  # the path replayed: "commanded" or "measured"

    @property
    def name(self) -> str:
        return Path(self.path).name


DRIVES = ("auto", "commanded", "measured")


def load_fit_session(session_dir: str | Path, drive: str = "auto") -> FitSession:
    """derived/metrics.parquet + the fingertip path to replay: ``measured`` the path the
    joint encoders measured (the path the cloth followed), ``commanded`` the recorded
    commands, ``auto`` the measured path whenever the log has encoder readings, else the
    commands (the session's ``drive_kind`` says which)."""
    from kerchief.stage.prepare import (
        commanded_path,
        measured_path,
        prepare_session,
        session_sim_params,
    )

    if drive not in DRIVES:
        raise ConfigError(f"drive must be one of {', '.join(DRIVES)}, got {drive!r}")
    metrics_path = confined(session_dir, "derived/metrics.parquet")
    if not metrics_path.exists():
        raise DataError(f"{session_dir}: not processed (no derived/metrics.parquet); run process")
    why = check_regular(metrics_path, "derived/metrics.parquet")
    if why:
        raise DataError(f"{session_dir}: {why}; run `kerchief process {session_dir}` again")
    try:
        table = pd.read_parquet(metrics_path, columns=["t_ns", "unfolding", "flags"])
    except (OSError, ValueError, KeyError) as exc:
        why = " ".join(str(exc).split())[:200]
        raise DataError(
            f"{session_dir}: unreadable derived/metrics.parquet ({why}); run process again"
        ) from None
    prepared = prepare_session(session_dir, ProcessOptions(simulate=False))
    kind = drive
    if drive == "auto":
        path = measured_path(prepared)
        kind = "measured" if path is not None else "commanded"
    if kind == "commanded":
        path = commanded_path(prepared)
    elif drive == "measured":
        path = measured_path(prepared)
    if path is None:
        raise DataError(f"{session_dir}: no {drive} fingertip path to replay (`kerchief info`)")
    flags = table["flags"].astype(str)
    measured = table["unfolding"].to_numpy(dtype=float)
    usable = np.isfinite(measured) & ~flags.str.contains("|".join(UNUSABLE_FLAGS), regex=True)
    t_ns, xy = path
    frame_t = table["t_ns"].to_numpy(dtype=np.int64)[usable.to_numpy()]
    inside = (frame_t >= t_ns[0]) & (frame_t <= t_ns[-1])
    if inside.sum() < 2:
        raise DataError(f"{session_dir}: fewer than 2 usable frames while commands ran")
    return FitSession(
        path=str(session_dir),
        drive=recorded_drive(t_ns, xy),
        t0_ns=int(t_ns[0]),
        frame_t_ns=frame_t[inside],
        measured=measured[usable.to_numpy()][inside],
        base=session_sim_params(prepared),
        drive_kind=kind,
    )


@dataclass(frozen=True)
class Problem:
    """Sessions, fitted fields, fixed overrides and the ensemble: what one evaluation needs."""

    sessions: tuple[FitSession, ...]
    specs: tuple[ParamSpec, ...]
    fixed: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    ensemble: int = SIM_ENSEMBLE

    def params(self, values: Sequence[float], session: FitSession) -> SimParams:
        changes = dict(self.fixed)
        changes.update({s.name: float(v) for s, v in zip(self.specs, values, strict=True)})
        return session.base.with_(**changes)

    def predictions(self, values: Sequence[float] | None) -> list[np.ndarray]:
        """Per session, the ensemble median at its usable frames (``None``: fixed only)."""
        return self.predictions_many([values])[0]

    def predictions_many(self, cands: Sequence[Sequence[float] | None]) -> list[list[np.ndarray]]:
        """:meth:`predictions` of many candidates, all in one batch of rollouts."""
        params = []
        for values in cands:
            for s in self.sessions:
                params.append(
                    s.base.with_(**dict(self.fixed)) if values is None else self.params(values, s)
                )
        drives = [s.drive for _ in cands for s in self.sessions]
        preds = predict_recorded(drives, params, seed=self.seed, ensemble=self.ensemble)
        n = len(self.sessions)
        return [
            [
                at_frames(s.t0_ns, s.frame_t_ns, p["t_s"], p["unfolding"])
                for s, p in zip(self.sessions, preds[c * n : (c + 1) * n], strict=True)
            ]
            for c in range(len(cands))
        ]

    def session_stats(self, values: Sequence[float] | None) -> np.ndarray:
        """Per session [frames, sum m^2, sum m p, sum p^2] (NaN for a refused parameter set)."""
        return self.session_stats_many([values])[0]

    def session_stats_many(self, cands: Sequence[Sequence[float] | None]) -> np.ndarray:
        """(candidates, sessions, 4) error statistics (m measured, p predicted, on the frames
        where both are finite); one batch of rollouts for them all."""
        out = np.full((len(cands), len(self.sessions), 4), np.nan)
        valid = []
        for c, values in enumerate(cands):
            try:
                for s in self.sessions:
                    if values is not None:
                        self.params(values, s)
                valid.append(c)
            except ConfigError:  # e.g. k_c above k_s, or a step the springs make unstable
                pass
        if not valid:
            return out
        for c, preds in zip(valid, self.predictions_many([cands[c] for c in valid]), strict=True):
            for k, (s, p) in enumerate(zip(self.sessions, preds, strict=True)):
                ok = np.isfinite(p)
                if ok.any():
                    m, q = s.measured[ok], p[ok]
                    out[c, k] = (ok.sum(), m @ m, m @ q, q @ q)
        return out


def fit_sessions(
    session_dirs: Sequence[str | Path],
    specs: Sequence[ParamSpec],
    *,
    fixed: dict[str, Any] | None = None,
    holdout: int = 0,
    bootstrap: int = BOOTSTRAP,
    generations: int = GENERATIONS,
    ensemble: int = SIM_ENSEMBLE,
    seed: int = 0,
    fit_gain: bool = True,
    drive: str = "auto",
    executor: str = "local",
    address: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict, Problem, list[np.ndarray], list[np.ndarray]]:
    """The fit -> (fit.json object, problem over all sessions, predictions before, after).

    ``fit_gain``: also fit one measurement gain g (measured ~ g x simulated; the error of
    the unfolded reference area and of the camera's area), in closed form per candidate: a
    nuisance parameter, on by default, refitted in every bootstrap replicate. The
    reference scene ("before") is scored with g = 1; "after" predictions include g.
    ``drive``: ``auto`` (default: the measured fingertip path where the log has joint
    encoders, else the commands), ``measured`` or ``commanded``.
    """
    if executor not in ("local", "ray"):
        raise ConfigError(f"executor must be 'local' or 'ray', got {executor!r}")
    if not 0 <= holdout < len(session_dirs):
        raise ConfigError(
            f"--holdout {holdout} must leave at least one of the {len(session_dirs)} sessions to fit"
        )
    if bootstrap < 0 or generations < 1:
        raise ConfigError("--bootstrap must be >= 0 and --generations >= 1")
    with contextlib.ExitStack() as stack:
        if executor == "ray":  # one cluster connection for every generation
            from kerchief.executors.ray_executor import RayConnection

            stack.enter_context(RayConnection(address))
        return _fit(
            session_dirs, specs, fixed, holdout, bootstrap, generations, ensemble, seed,
            fit_gain, drive, executor, address, progress,
        )  # fmt: skip


def _fit(session_dirs, specs, fixed, holdout, bootstrap, generations, ensemble, seed,
         fit_gain, drive, executor, address, progress):  # fmt: skip
    from kerchief import __version__
    from kerchief.modelling.fit_checks import eta_say, identifiability, profile_points

    sessions = tuple(load_fit_session(d, drive) for d in session_dirs)
    problem = Problem(sessions, tuple(specs), tuple(sorted((fixed or {}).items())), seed, ensemble)
    n_fit = len(sessions) - holdout
    train = Problem(sessions[:n_fit], problem.specs, problem.fixed, seed, ensemble)
    evaluate = ray_evaluator(train, address) if executor == "ray" else local_evaluator(train)
    boot_gens = max(4, generations // 4)
    rng = np.random.default_rng(seed)
    resamples = [np.bincount(rng.integers(0, n_fit, n_fit), minlength=n_fit)
                 for _ in range(bootstrap)]  # fmt: skip
    distinct = len({tuple(int(c) for c in counts) for counts in resamples})
    # generations at most, the distinct resamples' refits (a repeated one costs nothing), the
    # profile
    total = generations + distinct * boot_gens + 1
    step = eta_say(progress or (lambda text: None), total)
    done = [0]

    def tick(label: str) -> Callable[[], None]:
        def on_generation() -> None:
            done[0] += 1
            step(done[0], label)

        return on_generation

    base = sessions[0].base.with_(**dict(problem.fixed))
    start = np.array([min(max(s.scaled(float(getattr(base, s.name))), 0.05), 0.95) for s in specs])
    step(0, "fit")
    value, best_obj, gain, evals = cma_search(
        specs, evaluate, np.ones(n_fit), start=start, sigma=0.3, generations=generations,
        seed=seed, fit_gain=fit_gain, on_generation=tick("fit"),
    )  # fmt: skip
    done[0] = generations  # a search that converged early: the estimate moves on
    u_best = np.array([s.scaled(v) for s, v in zip(specs, value, strict=True)])
    boots = []
    refits: dict[tuple[int, ...], list[float]] = {}  # few sessions: resamples repeat
    for r, counts in enumerate(resamples):
        key = tuple(int(c) for c in counts)
        if key not in refits:
            v, _, g, e = cma_search(
                specs, evaluate, counts, start=u_best, sigma=BOOT_SIGMA, generations=boot_gens,
                seed=seed + 1 + r, fit_gain=fit_gain,
                on_generation=tick(f"bootstrap {r + 1}/{bootstrap}"),
            )  # fmt: skip
            refits[key] = [*v, g]
            evals += e
            done[0] = generations + len(refits) * boot_gens
        boots.append(refits[key])
    boots_arr = np.array(boots).reshape(len(boots), len(specs) + 1)
    # the profile: each parameter over its range, the others at the optimum, gain re-solved
    prof_obj, _ = objective(evaluate(profile_points(specs, value)), np.ones(n_fit), fit_gain)
    step(total, "profile")
    profile = np.sqrt(prof_obj).reshape(len(specs), -1)
    before = session_mse(problem.session_stats(None))
    after = session_mse(problem.session_stats(value), gain)
    kinds = sorted({s.drive_kind for s in sessions})
    result = {
        "params": {},
        "objective_before": rmse(before[:n_fit]),
        "objective_after": rmse(after[:n_fit]),
        "objective": "sqrt(mean over fitted sessions of each session's mean squared unfolding "
        "error on its usable frames); the prediction is the seeded ensemble's per-time median",
        "sessions": [
            {
                "session": s.path,
                "role": "fit" if k < n_fit else "holdout",
                "drive": s.drive_kind,
                "frames": int(s.measured.size),
                "rmse_before": math.sqrt(before[k]),
                "rmse_after": math.sqrt(after[k]),
            }
            for k, s in enumerate(sessions)
        ],
        "holdout": None,
        "measurement_gain": None,
        "nuisance": {},
        "identifiability": {},
        "fixed": dict(problem.fixed),
        "ensemble": ensemble,
        "seed": seed,
        "drive": kinds[0] if len(kinds) == 1 else "mixed",
        "drive_requested": drive,
        "drive_note": "measured: the fingertip path the joint encoders measured; commanded: "
        "the recorded commands (sessions without encoder readings)",
        "optimizer": f"CMA-ES (cmaes), {generations} generations max, {evals} evaluations",
        "evaluations": evals,  # candidates scored, each one ensemble per fitted session
        "bootstrap": {"replicates": bootstrap, "distinct_resamples": len(refits), "values": {},
                      "kind": "joint: every replicate refits all parameters and the gain"},
        "executor": executor,
        "kerchief_version": __version__,
    }  # fmt: skip
    names = [s.name for s in specs] + ["measurement_gain"]
    intervals = []
    for j, (name, v) in enumerate(zip(names, [*value, gain], strict=True)):
        col = boots_arr[:, j] if bootstrap else np.array([v])
        lo, hi = np.percentile(col, [2.5, 97.5]) if col.size > 1 else (v, v)
        # few sessions give few distinct resamples, and refits from the optimum lean to one
        # side: the interval is symmetric about the value, as wide as the farther percentile
        half = max(float(v - lo), float(hi - v), 0.0)
        # inside the searched range (a parameter's) or >= 0 (the gain): reaching an end of
        # the range is then what the identifiability check reports
        bounds = (specs[j].lo, specs[j].hi) if j < len(specs) else (0.0, math.inf)
        ends = [max(float(v - half), bounds[0]), min(float(v + half), bounds[1])]
        entry = {"value": float(v), "interval": ends,
                 "resamples": bootstrap, "distinct_resamples": len(refits)}  # fmt: skip
        if j < len(specs):
            intervals.append(entry["interval"])
            result["params"][name] = {**entry, "range": [specs[j].lo, specs[j].hi]}
        elif fit_gain:
            result["measurement_gain"] = entry
            result["nuisance"]["measurement_gain"] = entry
        if j < len(specs) or fit_gain:
            result["bootstrap"]["values"][name] = [float(x) for x in col] if bootstrap else []
    checks = identifiability(
        specs,
        value,
        intervals,
        boots_arr[:, : len(specs)],
        profile,
        math.sqrt(best_obj),
        len(refits),
    )
    for spec in specs:
        c = checks[spec.name]
        result["identifiability"][spec.name] = c
        p = result["params"][spec.name]
        p["identified"] = c["identified"]
        if not c["identified"]:  # the sessions cannot narrow it: the whole searched range
            p["bootstrap_interval"] = p["interval"]
            p["interval"] = [spec.lo, spec.hi]
    if holdout:
        result["holdout"] = {
            "sessions": holdout,
            "rmse_before": rmse(before[n_fit:]),
            "rmse_after": rmse(after[n_fit:]),
            "per_session": [
                {"session": s.path, "rmse_after": math.sqrt(after[n_fit + k])}
                for k, s in enumerate(sessions[n_fit:])
            ],
        }
    preds_before = problem.predictions(None)
    preds_after = [gain * p for p in problem.predictions(value)]
    return result, problem, preds_before, preds_after
