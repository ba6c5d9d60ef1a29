"""The search of ``kerchief sim fit``: the objective and CMA-ES over a fit's candidates.

A candidate's rollouts give per-session error statistics ``[frames, sum m^2, sum m p,
sum p^2]`` (m measured, p predicted); from them the objective (the session-weighted mean
of each session's mean squared error) and the measurement gain (closed-form least
squares, a nuisance parameter) follow without another rollout, so a bootstrap replicate
(sessions reweighted) re-weights the same statistics, and the gain costs no rollout. An ``Evaluate`` turns a generation
of candidates into those statistics: here in one batch of rollouts, or one Ray task per
candidate. What is evaluated (sessions, drives, the model) is ``fit.Problem``'s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from kerchief.errors import ConfigError
from kerchief.modelling.fit_space import ParamSpec

# a generation whose candidates all lie this close (scaled coordinates) ends the search:
# 0.1 % of a parameter's range, far below what the sessions can tell apart
CONVERGED_U = 1e-3


class Problem(Protocol):
    """What the search evaluates (``fit.Problem``): candidates -> per-session statistics."""

    def session_stats(self, values: Sequence[float] | None) -> np.ndarray: ...

    def session_stats_many(self, cands: Sequence[Sequence[float] | None]) -> np.ndarray: ...


def best_gain(stats: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Least-squares measurement gain g (measured ~ g x predicted) per candidate, for the
    session-weighted objective; stats (..., sessions, 4)."""
    w = np.asarray(weights, dtype=float) / stats[..., 0]
    return np.sum(w * stats[..., 2], axis=-1) / np.sum(w * stats[..., 3], axis=-1)


def session_mse(stats: np.ndarray, gain: np.ndarray | float = 1.0) -> np.ndarray:
    """Mean squared error per session of measured vs gain x predicted; stats (..., S, 4)."""
    g = np.asarray(gain, dtype=float)[..., None]
    n, mm, mp, pp = np.moveaxis(stats, -1, 0)
    return np.maximum(mm - 2.0 * g * mp + g * g * pp, 0.0) / n


def objective(
    stats: np.ndarray, weights: np.ndarray, fit_gain: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(session-weighted mean MSE, gain) per candidate; inf where a session has no error."""
    gain = best_gain(stats, weights) if fit_gain else np.ones(stats.shape[:-2])
    w = np.asarray(weights, dtype=float)
    obj = session_mse(stats, gain) @ (w / w.sum())
    return np.where(np.isfinite(obj), obj, np.inf), gain


def candidate_stats(problem: Problem, item: tuple[int, tuple[float, ...]]) -> np.ndarray:
    """One candidate's per-session statistics (what a Ray task runs)."""
    return problem.session_stats(item[1])


Evaluate = Callable[[list[np.ndarray]], np.ndarray]  # candidates -> (n, sessions, 4) stats


def local_evaluator(problem: Problem) -> Evaluate:
    """A whole generation in one batch of rollouts (lanes are independent: the same numbers
    as one candidate at a time)."""
    return lambda cands: problem.session_stats_many(cands)


def ray_evaluator(problem: Problem, address: str | None) -> Evaluate:
    """One Ray task per candidate (kerchief.executors.ray_executor.map_tasks)."""
    from kerchief.executors.local import WorkerDied
    from kerchief.executors.ray_executor import map_tasks

    work = functools.partial(candidate_stats, problem)

    def evaluate(cands: list[np.ndarray]) -> np.ndarray:
        rows: list[Any] = [None] * len(cands)
        items = [(k, tuple(float(v) for v in c)) for k, c in enumerate(cands)]
        for item, stats in map_tasks(work, items, address=address):
            if isinstance(stats, WorkerDied):
                raise ConfigError(f"fit candidate {item[1]}: {stats.describe()}")
            rows[item[0]] = stats
        return np.stack(rows)

    return evaluate


def cma_search(
    specs: Sequence[ParamSpec],
    evaluate: Evaluate,
    weights: np.ndarray,
    *,
    start: np.ndarray,
    sigma: float,
    generations: int,
    seed: int,
    fit_gain: bool = False,
    on_generation: Callable[[], None] | None = None,
) -> tuple[np.ndarray, float, float, int]:
    """CMA-ES over scaled coordinates in [0, 1]^d -> (best values, objective, gain, evaluations).

    The objective is the weighted mean of the per-session MSEs (weights: session counts).
    The search ends after ``generations``, or once a generation's candidates all lie within
    ``CONVERGED_U`` of each other.
    """
    from cmaes import CMA

    d = len(specs)
    bounds = np.tile([0.0, 1.0], (d, 1))
    opt = CMA(mean=np.clip(start, 0.0, 1.0), sigma=sigma, bounds=bounds, seed=seed)
    best_u, best_f, best_g, evals = np.clip(start, 0.0, 1.0), math.inf, 1.0, 0
    for _ in range(generations):
        us = [opt.ask() for _ in range(opt.population_size)]
        vals = [np.array([s.value(u_k) for s, u_k in zip(specs, u, strict=True)]) for u in us]
        obj, gain = objective(evaluate(vals), weights, fit_gain)
        obj = np.where(np.isfinite(obj), obj, 1e6)
        evals += len(us)
        k = int(np.argmin(obj))
        if obj[k] < best_f:
            best_u, best_f, best_g = us[k], float(obj[k]), float(gain[k])
        opt.tell(list(zip(us, obj.tolist(), strict=True)))
        if on_generation is not None:
            on_generation()
        if opt.should_stop() or np.ptp(np.array(us), axis=0).max() < CONVERGED_U:
            break
    values = np.array([s.value(u) for s, u in zip(specs, best_u, strict=True)])
    return values, best_f, best_g, evals


def rmse(mse: np.ndarray, weights: np.ndarray | None = None) -> float:
    w = np.ones_like(mse) if weights is None else np.asarray(weights, dtype=float)
    return float(math.sqrt(np.sum(w * mse) / np.sum(w)))
