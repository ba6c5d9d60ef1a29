"""The simulator run on a session's recorded commands: the ensemble replay whose per-time
median is the prediction that process, batch, live and sim fit compare with."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from kerchief.errors import ConfigError
from kerchief.metrics.series import median_of_few
from kerchief.sim import (
    SampledDrive,
    SimParams,
    rollout,
)
from kerchief.sim.batch import rollout_lanes
from kerchief.sim.drive import sample_drive
from kerchief.sim.kernel_numba import collision_pairs, integrate_members
from kerchief.sim.rollout import n_substeps_for, record_indices
from kerchief.sim.unfolding import particle_unfolding

SIM_ENSEMBLE = 8  # seeds per prediction of a recorded session: the model is multistable


def ensemble_seeds(seed: int, ensemble: int) -> list[int]:
    """The rollout seeds of an ensemble prediction (batch and live use the same ones)."""
    if ensemble < 1:
        raise ConfigError(f"ensemble must be >= 1, got {ensemble}")
    return [int(seed)] if ensemble == 1 else [int(seed) * ensemble + k for k in range(ensemble)]


def recorded_drive(t_ns: np.ndarray, contact_xy_m: np.ndarray) -> SampledDrive:
    """A recorded fingertip path (rotation-plane metres at host ns) as the sim's drive."""
    return SampledDrive.from_arrays(t_ns, contact_xy_m, time_unit="ns")


def at_frames(
    t0_ns: int, frame_t_ns: np.ndarray, t_s: np.ndarray, unfolding: np.ndarray
) -> np.ndarray:
    """A predicted series at frame times (same clock as the drive's ``t0_ns``); NaN outside."""
    ft = (np.asarray(frame_t_ns, dtype=np.int64) - int(t0_ns)) * 1e-9
    return np.interp(ft, t_s, unfolding, left=np.nan, right=np.nan)


def predict_recorded(
    drives: Sequence[SampledDrive],
    params: Sequence[SimParams],
    *,
    seed: int = 0,
    ensemble: int = SIM_ENSEMBLE,
    record_hz: float = 120.0,
) -> list[dict]:
    """The ensemble prediction of case j = (``drives[j]``, ``params[j]``), all cases side by
    side in one batch: per case ``t_s``, the per-time median ``unfolding``, every member's
    series ``members`` (ensemble, times) and ``final_unfolding`` (mean over the last second).
    The one replay of recorded commands (process, live and ``sim fit`` use it)."""
    if len(drives) != len(params) or not drives:
        raise ConfigError("predict_recorded needs one parameter set per drive (and > 0)")
    seeds = ensemble_seeds(seed, ensemble)
    p0 = params[0]
    n_of = [n_substeps_for(p0, float(d.t_s[-1])) for d in drives]
    n = max(n_of)
    rec = record_indices(p0, n, record_hz)
    lanes_p = [p for p in params for _ in seeds]
    lanes_d = [d for d in drives for _ in seeds]
    out_x, _ = rollout_lanes(lanes_p, lanes_d, seeds * len(drives), n, rec)
    out = []
    for j, (p, n_j) in enumerate(zip(params, n_of, strict=True)):
        keep = rec <= n_j
        x = out_x[j * len(seeds) : (j + 1) * len(seeds), keep]
        t_s = rec[keep] * p0.substep_s
        # the fan's apex: the contact the drive puts the cloth at (as the twin renders it)
        contact = sample_drive(p, drives[j], 0.0, n_j, noise=False).contact_m[rec[keep]]
        members = particle_unfolding(x, p.basis, p.unfolded_area_m2, contact)
        last = t_s >= t_s[-1] - 1.0 + 1e-12
        out.append(
            {
                "t_s": t_s,
                "unfolding": np.median(members, axis=0),
                "members": members,
                "final_unfolding": [float(v) for v in members[:, last].mean(axis=1)],
            }
        )
    return out


def simulate_recorded(
    t_ns: np.ndarray,
    contact_xy_m: np.ndarray,
    frame_t_ns: np.ndarray | None = None,
    *,
    params: SimParams | None = None,
    seed: int = 0,
    record_hz: float = 120.0,
    ensemble: int = 1,
) -> dict:
    """Run the sim on a recorded fingertip path (rotation-plane metres at host ns) and give the
    predicted unfolding, at ``frame_t_ns`` if given (same clock as ``t_ns``).

    With ``ensemble`` > 1 the prediction is the per-time median of that many rollouts
    (seeds ``seed * ensemble + k``, :func:`predict_recorded`): which attractor one rollout
    ends on depends on its start jitter. ``result`` is then the member whose final unfolding
    is closest to the ensemble's median, for drawing; ``final_unfolding`` lists every member's.
    """
    seeds = ensemble_seeds(seed, ensemble)
    params = params or SimParams()
    drive = recorded_drive(t_ns, contact_xy_m)
    duration = float(drive.t_s[-1])
    if ensemble == 1:
        drawn = seeds[0]
        result = rollout(params, drive, duration, seed=drawn, record_hz=record_hz)
        t_s, unfolding, finals = result.t_s, result.unfolding, [result.final_unfolding]
    else:
        pred = predict_recorded(
            [drive], [params], seed=seed, ensemble=ensemble, record_hz=record_hz
        )[0]
        t_s, unfolding, finals = pred["t_s"], pred["unfolding"], pred["final_unfolding"]
        drawn = seeds[int(np.argmin(np.abs(np.asarray(finals) - np.median(finals))))]
        result = rollout(params, drive, duration, seed=drawn, record_hz=record_hz)
    out = {
        "t_s": t_s,
        "unfolding": unfolding,
        "result": result,
        "seeds": seeds,
        "final_unfolding": finals,
        "drawn_seed": drawn,
        "params": params,
    }
    if frame_t_ns is not None:
        out["frame_unfolding"] = at_frames(int(np.asarray(t_ns)[0]), frame_t_ns, t_s, unfolding)
    return out


class IncrementalSimulator:
    """The cloth model driven by a timeline's commanded fingertip path, advanced up to each
    frame as frames come (process and live both: the one per-frame prediction).

    World frame as the twin's and the dashboard's: rotation plane xy, origin at the
    fingertip's rest position (base z minus D + L). Time zero is the first command. Each
    advance integrates from the last frame's time to this one's in whole sub-steps on a
    :class:`~kerchief.sim.drive.SampledDrive` over the commands from the one before the last
    frame through the first one after this frame. With ``ensemble`` > 1 it runs that many
    rollouts (seeds :func:`ensemble_seeds`) and predicts their median unfolding, because
    the model is multistable; the member closest to the median is the one drawn.
    """

    def __init__(
        self, timeline: Any, params: SimParams | None = None, *, seed: int = 0,
        backend: str = "numba", ensemble: int = SIM_ENSEMBLE,
    ) -> None:  # fmt: skip
        self.timeline = timeline
        self.params = params or SimParams()
        self.seeds = ensemble_seeds(seed, ensemble)
        self.backend = backend
        g = timeline.geometry
        self._z0_m = g.d_m + g.fingertip_offset_m
        self._xs: np.ndarray | None = None  # (members, 8, 3) positions, one row a member
        self._vs: np.ndarray | None = None
        self.t_ns: int | None = None  # time of the current state
        self.t0_ns: int | None = None
        self.contact_m: np.ndarray | None = None
        self.history_t_ns: list[int] = []  # per advanced frame: time and member unfolding
        self.history_members: list[np.ndarray] = []
        self._unfolding_cache: tuple[np.ndarray, float] | None = None  # of the current state
        self._pairs = collision_pairs(self.params)  # once, not per member and frame
        if backend == "numba":
            self._load_kernels()

    def _load_kernels(self) -> None:
        """Settle, integrate and measure one scratch member once, so the compiled kernels'
        machine code is loaded from numba's cache (~0.2 s) before a frame waits on it: the
        first command would otherwise stall that frame, and live drops the frames behind it."""
        from kerchief.sim.kernel_numba import pack_params
        from kerchief.sim.rollout import initial_state

        p = self.params
        drive = SampledDrive.from_arrays([0.0, 1.0], np.zeros((2, 3)))
        x, v = initial_state(p, drive, self.seeds[0], self.backend)
        arrays = sample_drive(p, drive, 0.0, 1, noise=False, substep_s=p.substep_s)
        xs, vs = x[None].copy(), v[None].copy()
        self._integrate(arrays, pack_params(p, p.substep_s), np.array([1]), xs, vs)
        particle_unfolding(xs, p.basis, p.unfolded_area_m2)

    def _member_unfolding(self) -> tuple[np.ndarray, float]:
        # once per state, all members in one call, with their median: a frame asks thrice
        if self._unfolding_cache is None:
            p = self.params
            u = np.asarray(particle_unfolding(self._xs, p.basis, p.unfolded_area_m2), float)
            self._unfolding_cache = u, median_of_few(u)
        return self._unfolding_cache

    @property
    def positions_m(self) -> np.ndarray | None:
        if self._xs is None:
            return None
        u, median = self._member_unfolding()
        return self._xs[int(np.argmin(np.abs(u - median)))].copy()

    def unfolding(self) -> float:
        if self._xs is None:
            return float("nan")
        return self._member_unfolding()[1]

    def final_unfolding(self) -> list[float]:
        """Every member's mean unfolding over the last second of advanced frames."""
        if not self.history_t_ns:
            return []
        t = np.asarray(self.history_t_ns)
        last = t >= t[-1] - 1_000_000_000
        return [float(v) for v in np.asarray(self.history_members)[last].mean(axis=0)]

    def _start(self, plane0: np.ndarray, t0_ns: int) -> None:
        from kerchief.sim.rollout import initial_state

        self.t0_ns = self.t_ns = int(t0_ns)
        start = SampledDrive.from_arrays([0.0, 1.0], np.repeat(plane0[None], 2, axis=0))
        states = [initial_state(self.params, start, seed, self.backend) for seed in self.seeds]
        self._xs = np.array([x for x, _ in states])
        self._vs = np.array([v for _, v in states])
        self._unfolding_cache = None
        self.contact_m = plane0 @ self.params.basis

    def advance_to(self, t_ns: int) -> bool:
        """Integrate up to ``t_ns``; False while no command has come yet."""
        from kerchief.sim.drive import sample_drive
        from kerchief.sim.kernel_numba import pack_params

        since = self.t_ns if self.t_ns is not None else -(2**62)
        t, tips = self.timeline.commanded_path(since, int(t_ns))
        if t.size == 0:
            return False
        plane = tips.copy()
        plane[:, 2] -= self._z0_m
        if t.size == 1:  # one sample: hold it
            t = np.array([t[0], t[0] + 1], dtype=np.int64)
            plane = np.repeat(plane, 2, axis=0)
        if self._xs is None:
            self._start(plane[0], int(t[0]))
        dt_s = (int(t_ns) - self.t_ns) * 1e-9
        if dt_s > 0:
            p = self.params
            n_sub = max(1, round(dt_s / p.substep_s))
            h = dt_s / n_sub
            drive = SampledDrive.from_arrays((t - self.t0_ns) * 1e-9, plane)
            t_prev_s = (self.t_ns - self.t0_ns) * 1e-9
            arrays = sample_drive(p, drive, t_prev_s, n_sub, noise=False, substep_s=h)
            self._integrate(arrays, pack_params(p, h), np.array([n_sub]), self._xs, self._vs)
            self._unfolding_cache = None
            self.t_ns = int(t_ns)
            self.contact_m = np.asarray(arrays.contact_m[-1], float).copy()
        self.history_t_ns.append(int(t_ns))
        self.history_members.append(self._member_unfolding()[0])
        return True

    def _integrate(
        self, arrays: Any, prm: np.ndarray, rec: np.ndarray, xs: np.ndarray, vs: np.ndarray
    ) -> None:
        """Every member (``xs``, ``vs``) through ``arrays`` in place: one compiled call for
        all of them (the same per-member kernel, so the same numbers as member by member)."""
        from kerchief.sim.rollout import run_kernel

        if self.backend != "numba":
            for x, v in zip(xs, vs, strict=True):
                run_kernel(self.params, x, v, arrays, rec, backend=self.backend, prm=prm,
                           pairs=self._pairs)  # fmt: skip
            return
        p = self.params
        si, sj, rest = p.springs
        out = np.empty((len(xs), rec.size, *xs.shape[1:]))
        integrate_members(xs, vs, arrays.contact_m, arrays.rest_radius_m,
                          arrays.xi_rand, prm, si, sj, rest, p.material_xy_m, *self._pairs,
                          rec, out, np.empty_like(out))  # fmt: skip
