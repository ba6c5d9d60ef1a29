"""Live wrist state and a live simulator: CAN traffic decoded message by message as it arrives.

:class:`LiveWristState` is the incremental form of
:func:`kerchief.control.wrist_log.decode_wrist_log`: every message goes through
``WristProtocol.decode``; each joint-encoder frame adds a row holding the latest value of
every bus signal (the same rows the batch decoder makes), kept in a bounded history. The
state at a frame time is interpolated between rows and, after the newest row, held for
at most ``max_gap_ns`` (the newest encoder frame may be a few ms older than the frame).
Until a joint-encoder frame arrives, rows come from the motors' encoder estimates and the
joint angles from the motor positions, as the batch decoder does on an ODrive-only bus
(``source`` says which); the first joint-encoder frame starts the history afresh.

:class:`LiveSimulator` advances the particle-spring cloth (:mod:`kerchief.sim`, Numba
kernel) on the commanded fingertip path as the commands come in, exactly as the twin
advances its cloth per frame interval: a :class:`~kerchief.sim.drive.SampledDrive` over the
recent samples, sampled into sub-steps and integrated up to the frame's time.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable
from typing import Any

import can
import numpy as np

from kerchief.control.kinematics import (
    fingertip_position_m,
    joint_angles_from_tendons,
    joints_from_encoder_angles,
    tendon_from_motor_revolutions,
)
from kerchief.control.protocol import DecodeStats, WristProtocol
from kerchief.control.wrist_log import (  # the batch decoder's rows
    BUS_COLUMNS,
    SOURCE_JOINT_ENCODERS,
    SOURCE_MOTOR_ENCODERS,
    motor_joint_angles,
    unwrap_finite,
)
from kerchief.errors import ConfigError
from kerchief.metrics.align import align_continuous
from kerchief.stage.simulate import ensemble_seeds
from kerchief.types import WristGeometry

DEFAULT_HISTORY_ROWS = 512  # ~1 s of encoder frames at 500 Hz
DEFAULT_MAX_GAP_NS = 100_000_000  # as the batch pipeline's MAX_SIGNAL_GAP_NS
# metrics column -> wrist signal (after the derived columns are filled in)
_WRIST_COLUMNS = {
    "cmd_alpha_rad": "cmd_alpha",
    "cmd_beta_rad": "cmd_beta",
    "meas_alpha_rad": "meas_alpha",
    "meas_beta_rad": "meas_beta",
    "joint_1_rad": "joint_1",
    "joint_2_rad": "joint_2",
    "motor_cmd_1_rev": "motor_cmd_1",
    "motor_cmd_2_rev": "motor_cmd_2",
    "motor_pos_1_rev": "motor_pos_1",
    "motor_pos_2_rev": "motor_pos_2",
    "motor_vel_1_rev_s": "motor_vel_1",
    "motor_vel_2_rev_s": "motor_vel_2",
}


class LiveWristState:
    """Thread-safe: ``push`` from the CAN reader, ``values_at`` from the processing stage."""

    def __init__(
        self,
        geometry: WristGeometry | None = None,
        protocol: WristProtocol | None = None,
        *,
        history_rows: int = DEFAULT_HISTORY_ROWS,
        max_gap_ns: int = DEFAULT_MAX_GAP_NS,
        motor_zero_rev: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if history_rows < 2:
            raise ConfigError(f"history_rows must be >= 2, got {history_rows}")
        self.geometry = geometry or WristGeometry()
        self.protocol = protocol or WristProtocol()
        self.max_gap_ns = int(max_gap_ns)
        self.motor_zero_rev = motor_zero_rev
        self.stats = DecodeStats()
        self._current = dict.fromkeys(BUS_COLUMNS, math.nan)
        self._rows: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=history_rows)
        self._seen_reference = False  # a Wrist_Reference frame was on the bus
        self._lock = threading.Lock()
        self.encoder_rows = 0
        self.source = SOURCE_MOTOR_ENCODERS  # until the first joint-encoder frame
        self._fresh: set[str] = set()  # motors that reported since the last motor row

    def push(self, msg: can.Message) -> None:
        with self._lock:
            values = self.protocol.decode(msg, self.stats)
            if values is None:
                return
            for role, value in values.items():
                if role in self._current:
                    self._current[role] = value
            if "cmd_alpha" in values:
                self._seen_reference = True
            encoder = "joint_1" in values
            if encoder and self.source == SOURCE_MOTOR_ENCODERS:
                self.source = SOURCE_JOINT_ENCODERS
                self._rows.clear()  # motor-derived rows are not mixed with encoder rows
            motor = False
            if not encoder and self.source == SOURCE_MOTOR_ENCODERS:
                self._fresh.update(r for r in ("motor_pos_1", "motor_pos_2") if r in values)
                motor = len(self._fresh) == 2  # a row once both motors have reported anew
            if motor:
                self._fresh.clear()
            if encoder or motor:
                t_ns = round(msg.timestamp * 1e9)
                if self._rows and t_ns <= self._rows[-1][0]:
                    return  # out of order or repeated: the history stays strictly increasing
                self._rows.append((t_ns, tuple(self._current[c] for c in BUS_COLUMNS)))
                self.encoder_rows += encoder

    def push_many(self, messages: Iterable[can.Message]) -> None:
        for msg in messages:
            self.push(msg)

    def columns(self) -> dict[str, np.ndarray]:
        """The history as wrist-log columns (derived joint angles filled in)."""
        with self._lock:
            rows = list(self._rows)
            reference = self._seen_reference
            source = self.source
        t = np.array([r[0] for r in rows], dtype=np.int64)
        table = np.array([r[1] for r in rows], dtype=float).reshape(len(rows), len(BUS_COLUMNS))
        cols = {name: table[:, i] for i, name in enumerate(BUS_COLUMNS)}
        cols["t_ns"] = t
        g, zero = self.geometry, self.motor_zero_rev
        l_r = tendon_from_motor_revolutions(cols["motor_cmd_1"] - zero[0], g)
        l_p = tendon_from_motor_revolutions(cols["motor_cmd_2"] - zero[1], g)
        motor_a, motor_b = joint_angles_from_tendons(l_r, l_p, g, strict=False)
        if not reference:  # another controller: the commands implied by the motor targets
            cols["cmd_alpha"], cols["cmd_beta"] = motor_a, motor_b
        cols["meas_alpha"], cols["meas_beta"] = joints_from_encoder_angles(
            cols["joint_1"], cols["joint_2"]
        )
        if source == SOURCE_MOTOR_ENCODERS:
            cols["meas_alpha"], cols["meas_beta"] = motor_joint_angles(
                cols["motor_pos_1"], cols["motor_pos_2"], g, zero
            )
        return cols

    def values_at(self, t_ns: int) -> dict[str, float]:
        """Metrics-table wrist columns at ``t_ns`` (NaN where nothing is known): interpolated
        between rows as the batch pipeline aligns them, and held for at most ``max_gap_ns``
        after the newest row."""
        cols = self.columns()
        at = np.array([int(t_ns)], dtype=np.int64)
        out = {}
        for name, src in _WRIST_COLUMNS.items():
            values = unwrap_finite(cols[src]) if src.endswith("alpha") else cols[src]
            v = float(
                align_continuous(cols["t_ns"], values, at, self.max_gap_ns, self.max_gap_ns)[0]
            )
            out[name] = math.remainder(v, 2 * math.pi) if src.endswith("alpha") else v
        return self._with_tips(out)

    def _with_tips(self, out: dict[str, float]) -> dict[str, float]:
        cmd = fingertip_position_m(out["cmd_alpha_rad"], out["cmd_beta_rad"], self.geometry)
        meas = fingertip_position_m(out["meas_alpha_rad"], out["meas_beta_rad"], self.geometry)
        for k, axis in enumerate("xyz"):
            out[f"cmd_tip_{axis}_m"] = float(cmd[k])
            out[f"meas_tip_{axis}_m"] = float(meas[k])
        out["tracking_error_mm"] = float(1e3 * np.linalg.norm(cmd - meas))
        return out

    def commanded_path(self, since_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns, fingertip xyz in the base frame) of the commanded rows from ``since_ns``
        on, plus the one row before it (so the path covers ``since_ns``)."""
        cols = self.columns()
        ok = np.isfinite(cols["cmd_alpha"]) & np.isfinite(cols["cmd_beta"])
        t = cols["t_ns"][ok]
        if t.size == 0:
            return t, np.zeros((0, 3))
        first = max(0, int(np.searchsorted(t, since_ns, side="right")) - 1)
        a, b = cols["cmd_alpha"][ok][first:], cols["cmd_beta"][ok][first:]
        return t[first:], fingertip_position_m(a, b, self.geometry).reshape(-1, 3)


class LiveSimulator:
    """The cloth model driven by the commanded fingertip path, advanced up to each frame.

    World frame as the twin's and the dashboard's: rotation plane xy, origin at the
    fingertip's rest position (base z minus D + L). Time zero is the first command seen.
    With ``ensemble`` > 1 it runs that many rollouts (seeds ``seed * ensemble + k``, as
    the batch pipeline does) and predicts their median unfolding, because the model is
    multistable; the member closest to the median is the one drawn. ``ensemble=1`` is
    the single rollout of seed ``seed``.
    """

    def __init__(
        self,
        wrist: LiveWristState,
        params: Any = None,
        *,
        seed: int = 0,
        backend: str = "numba",
        ensemble: int = 1,
    ) -> None:
        from kerchief.sim import SimParams

        self.wrist = wrist
        self.params = params or SimParams()
        self.seed = int(seed)
        self.seeds = ensemble_seeds(seed, ensemble)
        self.backend = backend
        g = wrist.geometry
        self._z0_m = g.d_m + g.fingertip_offset_m
        self._xs: list[np.ndarray] = []
        self._vs: list[np.ndarray] = []
        self.t_ns: int | None = None  # time of the current state
        self.t0_ns: int | None = None
        self.contact_m: np.ndarray | None = None

    def _member_unfolding(self) -> np.ndarray:
        from kerchief.sim.unfolding import particle_unfolding

        p = self.params
        return np.array(
            [float(particle_unfolding(x, p.basis, p.unfolded_area_m2)) for x in self._xs]
        )

    @property
    def positions_m(self) -> np.ndarray | None:
        if not self._xs:
            return None
        if len(self._xs) == 1:
            return self._xs[0].copy()
        u = self._member_unfolding()
        return self._xs[int(np.argmin(np.abs(u - np.median(u))))].copy()

    def unfolding(self) -> float:
        if not self._xs:
            return math.nan
        return float(np.median(self._member_unfolding()))

    def advance_to(self, t_ns: int) -> bool:
        """Integrate up to ``t_ns``; False while no command has arrived yet."""
        from kerchief.sim.drive import SampledDrive, sample_drive
        from kerchief.sim.kernel_numba import pack_params
        from kerchief.sim.rollout import initial_state, run_kernel

        since = self.t_ns if self.t_ns is not None else -(2**62)
        t, tips = self.wrist.commanded_path(since)
        if t.size == 0:
            return False
        plane = tips.copy()
        plane[:, 2] -= self._z0_m
        if t.size == 1:  # one sample: hold it
            t = np.array([t[0], t[0] + 1], dtype=np.int64)
            plane = np.repeat(plane, 2, axis=0)
        p = self.params
        if not self._xs:
            self.t0_ns = self.t_ns = int(t[0])
            start = SampledDrive.from_arrays([0.0, 1.0], np.repeat(plane[:1], 2, axis=0))
            for seed in self.seeds:
                x, v = initial_state(p, start, seed, self.backend)
                self._xs.append(np.array(x))
                self._vs.append(np.array(v))
            self.contact_m = plane[0] @ p.basis
        dt_s = (int(t_ns) - self.t_ns) * 1e-9
        if dt_s <= 0:
            return True
        n_sub = max(1, round(dt_s / p.substep_s))
        h = dt_s / n_sub
        drive = SampledDrive.from_arrays((t - self.t0_ns) * 1e-9, plane)
        t_prev_s = (self.t_ns - self.t0_ns) * 1e-9
        arrays = sample_drive(p, drive, t_prev_s, n_sub, noise=False, substep_s=h)
        prm = pack_params(p, h)
        for x, v in zip(self._xs, self._vs, strict=True):
            run_kernel(p, x, v, arrays, np.array([n_sub]), backend=self.backend, prm=prm)
        self.t_ns = int(t_ns)
        self.contact_m = np.asarray(arrays.contact_m[-1], float).copy()
        return True
