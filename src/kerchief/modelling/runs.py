"""Wiring the strategies of :mod:`kerchief.control` into the simulator: single runs, the
strategy comparison, parameter sweeps (local or Ray) and the simulator benchmark."""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kerchief.control.strategies import STRATEGIES, make_strategy
from kerchief.errors import ConfigError
from kerchief.sim import (
    SimParams,
    finite_time_jacobian_radius,
    floquet_analysis,
    rollout,
    rollout_batch,
)
from kerchief.sim.batch import threads
from kerchief.sim.params import build_params
from kerchief.sim.settle import clear_settled

PERIODIC_RESIDUAL = 1e-8  # |P(X) - X| below this counts as a periodic orbit
SUCCESS_UNFOLDING = 0.9
STRATEGY_PREFIX = "strategy."


BENCH_BATCH = 256


def parse_assignments(items: Iterable[str] | None, what: str = "--sim-param") -> dict[str, str]:
    """``["k=v", ...]`` -> dict; a malformed item is refused by name."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ConfigError(f"{what} expects NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def build_strategy(name: str, overrides: Mapping[str, str] | None = None):
    vals = {}
    for k, v in (overrides or {}).items():
        try:
            vals[k] = float(v)
        except ValueError:
            raise ConfigError(f"strategy parameter {k} must be a number, got {v!r}") from None
    return make_strategy(name, **vals)


def trajectory_table(result) -> pd.DataFrame:
    """One row per recorded time: t_s, unfolding, contact and particle positions (metres)."""
    cols: dict[str, np.ndarray] = {"t_s": result.t_s, "unfolding": result.unfolding}
    for j, axis in enumerate("xyz"):
        cols[f"contact_{axis}_m"] = result.contact_m[:, j]
    for i in range(result.positions_m.shape[1]):
        for j, axis in enumerate("xyz"):
            cols[f"p{i}_{axis}_m"] = result.positions_m[:, i, j]
    return pd.DataFrame(cols)


def _write_table(df: pd.DataFrame, out: str | Path) -> str:
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".parquet":
        df.to_parquet(tmp, index=False)
    elif path.suffix == ".csv":
        df.to_csv(tmp, index=False)
    else:
        raise ConfigError(f"output {out!r} must end in .parquet or .csv")
    tmp.replace(path)
    return str(path)


def run_strategy(
    strategy: str,
    *,
    strategy_params: Mapping[str, str] | None = None,
    params: SimParams | None = None,
    duration_s: float = 10.0,
    seed: int = 0,
    record_hz: float = 120.0,
    out: str | Path | None = None,
    backend: str = "numba",
) -> dict:
    """One rollout of a named strategy -> final unfolding, t90, steady time (None if not reached)."""
    params = params or SimParams()
    drive = build_strategy(strategy, strategy_params)
    result = rollout(params, drive, duration_s, seed=seed, record_hz=record_hz, backend=backend)
    summary = {"strategy": strategy, **result.summary(), "duration_s": duration_s, "seed": seed}
    if out is not None:
        summary["out"] = _write_table(trajectory_table(result), out)
    return summary


def analyse_strategy(
    name: str,
    params: SimParams,
    *,
    strategy_params: Mapping[str, str] | None = None,
    duration_s: float = 20.0,
    seeds: int = 0,
    seed: int = 0,
) -> dict:
    """Deterministic rollout, Newton/Floquet at the last Poincaré sample, noisy success rate."""
    drive = build_strategy(name, strategy_params)
    det = params.with_(noise=False)
    result = rollout(det, drive, duration_s, seed=seed, record_hz=60.0)
    row = {"name": name, **result.summary()}
    row.update(periodic=False, floquet_max_abs=None, newton_residual=None)
    row["finite_time_jacobian_radius"] = None
    if len(result.poincare_t_s) >= 2:
        t0, x0 = float(result.poincare_t_s[-1]), result.poincare_states[-1]
        fp = floquet_analysis(det, drive, x0, t0, drive.period_s)
        row["newton_residual"] = fp.residual
        row["periodic"] = bool(fp.converged and fp.residual < PERIODIC_RESIDUAL)
        # Multipliers only mean something at a converged orbit: report them only there.
        row["floquet_max_abs"] = fp.max_abs_multiplier if row["periodic"] else None
        t1, x1 = float(result.poincare_t_s[-2]), result.poincare_states[-2]
        row["finite_time_jacobian_radius"] = finite_time_jacobian_radius(
            det, drive, x1, t1, drive.period_s
        )
    row["noisy_success_rate"] = None
    if seeds > 0:
        batch = rollout_batch(
            params.with_(noise=True), drive, duration_s, range(seed, seed + seeds)
        )
        row["noisy_success_rate"] = float(np.mean(batch.final_unfolding() >= SUCCESS_UNFOLDING))
    return row


def compare_strategies(
    params: SimParams | None = None, *, seeds: int = 0, duration_s: float = 20.0
) -> dict:
    """The paper's strategy comparison, re-measured with this simulator."""
    params = params or SimParams()
    rows = [analyse_strategy(n, params, seeds=seeds, duration_s=duration_s) for n in STRATEGIES]
    return {
        "strategies": rows,
        "duration_s": duration_s,
        "seeds": seeds,
        "note": (
            "floquet_max_abs: multipliers of a converged periodic orbit (Newton on P(X)=X, "
            "newton_residual); finite_time_jacobian_radius: spectral radius of the one-period "
            "Jacobian at the trajectory's state one period before the end (no fixed point)."
        ),
    }


def _grid(grid: Mapping[str, Sequence[str]]) -> list[dict[str, str]]:
    if not grid:
        raise ConfigError("a sweep needs at least one --grid NAME=V1,V2,...")
    names = list(grid)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]


def sweep_point(
    point: Mapping[str, str],
    *,
    strategy: str,
    strategy_params: Mapping[str, str] | None,
    base: SimParams,
    duration_s: float,
    seeds: int,
    floquet: bool,
) -> dict:
    """One grid point of :func:`sweep` -> its table row (also what a Ray task runs)."""
    sim_over = {k: v for k, v in point.items() if not k.startswith(STRATEGY_PREFIX)}
    strat_over = dict(strategy_params or {})
    strat_over.update(
        {k[len(STRATEGY_PREFIX) :]: v for k, v in point.items() if k.startswith(STRATEGY_PREFIX)}
    )
    p = build_params(sim_over, base)
    if floquet:
        row = analyse_strategy(
            strategy, p, strategy_params=strat_over, duration_s=duration_s, seeds=seeds
        )
    else:
        row = run_strategy(strategy, strategy_params=strat_over, params=p, duration_s=duration_s)
    return {**point, **{k: v for k, v in row.items() if k not in ("name", "strategy")}}


def sweep(
    grid: Mapping[str, Sequence[str]],
    *,
    strategy: str = "accel",
    strategy_params: Mapping[str, str] | None = None,
    params: SimParams | None = None,
    duration_s: float = 20.0,
    seeds: int = 0,
    floquet: bool = True,
    out: str | Path | None = None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
) -> dict:
    """Every combination of ``grid`` (sim fields, or ``strategy.<field>``) -> a table row.

    ``executor="ray"`` runs each point as a Ray task (``address`` as Ray understands it;
    None starts a local cluster); the rows are the same, in the same order.
    """
    if executor not in ("local", "ray"):
        raise ConfigError(f"executor must be 'local' or 'ray', got {executor!r}")
    base = params or SimParams()
    points = _grid(grid)
    for point in points:  # validate everything before the first long rollout
        sim_over = {k: v for k, v in point.items() if not k.startswith(STRATEGY_PREFIX)}
        build_params(sim_over, base)
    settings = dict(
        strategy=strategy,
        strategy_params=strategy_params,
        base=base,
        duration_s=duration_s,
        seeds=seeds,
        floquet=floquet,
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(points), desc="sim sweep", unit="point")
    tick = bar.update if bar is not None else (lambda n: None)
    try:
        if executor == "ray":
            from kerchief.executors.local import WorkerDied
            from kerchief.executors.ray_executor import map_tasks

            work = functools.partial(_indexed_point, settings)
            rows = [None] * len(points)
            for (k, _), row in map_tasks(work, list(enumerate(points)), address=address):
                if isinstance(row, WorkerDied):
                    raise ConfigError(f"sweep point {points[k]}: {row.describe()}")
                rows[k] = row
                tick(1)
        else:
            rows = []
            for point in points:
                rows.append(sweep_point(point, **settings))
                tick(1)
    finally:
        if bar is not None:
            bar.close()
    df = pd.DataFrame(rows)
    result = {"strategy": strategy, "rows": rows}
    if out is not None:
        result["out"] = _write_table(df, out)
    return result


def _indexed_point(settings: Mapping[str, Any], item: tuple[int, Mapping[str, str]]) -> dict:
    return sweep_point(item[1], **settings)


def _best_ms(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def bench(repeats: int = 5) -> dict:
    """Side-by-side timings of one run: 10 s rollout (Numba, NumPy), 256 batched, Floquet."""
    from kerchief.sim.drive import sample_drive
    from kerchief.sim.rollout import initial_state, run_kernel

    params = SimParams()
    drive = make_strategy("accel")
    n = int(round(10.0 / params.substep_s))
    arrays = sample_drive(params, drive, 0.0, n, noise=False)
    x0, v0 = initial_state(params, drive, 0)
    rec = np.arange(0, n + 1, 10)

    def integrate(backend: str) -> None:
        run_kernel(params, x0.copy(), v0.copy(), arrays, rec, backend=backend)

    integrate("numba")  # compile / load the cache outside the timing
    numba_ms = _best_ms(lambda: integrate("numba"), repeats)
    numpy_ms = _best_ms(lambda: integrate("numpy"), 1)
    noisy = params.with_(noise=True)
    # The same work per rollout as one batch member: noisy drive sampling, settling, recording.
    full_ms = _best_ms(lambda: rollout(noisy, drive, 10.0, seed=10**6, record_hz=30.0), 1)
    for precision in ("float64", "float32"):  # compile the batched kernels
        rollout_batch(noisy, drive, 1.0, range(2), precision=precision)
    # CPU time of every thread of this process: one core's time, however busy the box is;
    # every lane settles (no settled state kept from the warm-up above)
    clear_settled()
    t0, c0 = time.perf_counter(), time.process_time()
    rollout_batch(noisy, drive, 10.0, range(BENCH_BATCH))
    batch_s, batch_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    clear_settled()
    c0 = time.process_time()
    rollout_batch(noisy, drive, 10.0, range(BENCH_BATCH), precision="float32")
    batch32_cpu_s = time.process_time() - c0
    res = rollout(params, drive, 20.0, record_hz=10.0)
    t_p, x_p = float(res.poincare_t_s[-1]), res.poincare_states[-1]
    floquet_analysis(params, drive, x_p, t_p, drive.period_s)
    floquet_ms = _best_ms(lambda: floquet_analysis(params, drive, x_p, t_p, drive.period_s), 3)
    c0 = time.process_time()  # all threads: what Floquet costs however busy the box is
    floquet_analysis(params, drive, x_p, t_p, drive.period_s)
    floquet_cpu_ms = (time.process_time() - c0) * 1e3
    return {
        "rollout_10s_ms": numba_ms,
        "numpy_reference_10s_ms": numpy_ms,
        "speedup": numpy_ms / numba_ms,
        "rollout_10s_full_ms": full_ms,
        "batch256_s": batch_s,
        "batch256_per_rollout_ms": batch_s / BENCH_BATCH * 1e3,
        "batch_rollout_ms_per_core": batch_cpu_s / BENCH_BATCH * 1e3,
        "batch_rollout_ms_per_core_float32": batch32_cpu_s / BENCH_BATCH * 1e3,
        "batch_threads": threads(),
        "floquet_ms": floquet_ms,
        "floquet_cpu_ms": floquet_cpu_ms,
        "notes": (
            "rollout: 12000 sub-steps from the settled drape (settling excluded); "
            "rollout_10s_full: one noisy 10 s rollout with drive sampling and settling, the "
            "per-rollout work of batch256 (256 noisy 10 s rollouts, settling and noise "
            "inside the batch); batch_rollout_ms_per_core: the batch's CPU time (all its "
            "threads) per rollout (float32: the same batch with precision='float32', the "
            "figure the <= 1 ms target of issue 23 is judged on, as the issue allows); "
            "batch256_per_rollout_ms: its wall time per rollout; floquet: Newton on "
            "P(X)=X from the state at the last Poincare sample of a 20 s ramp (best of 3, wall); "
            "floquet_cpu_ms: one such solve's CPU time over all threads."
        ),
    }
