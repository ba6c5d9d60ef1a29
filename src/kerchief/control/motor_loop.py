"""The part of every wrist controller that is not its plan: the bus, the start, the limits.

A :class:`MotorLoop` runs one :meth:`~MotorLoop.step` per control cycle: it reads the bus
(joint encoders, motor estimates), waits for the first encoder frame and starts from the
pose it reports, asks its subclass for a tendon-space target (:meth:`MotorLoop._target`),
passes it through every limit of :mod:`limits` (counted in ``counters``) and sends the
motor commands. No joint-encoder frame for ``encoder_timeout_s`` (or none at all within
``startup_timeout_s``) sends Set_Axis_State IDLE to both motors and raises
:class:`SafetyStop`. The hierarchical controller (:mod:`controller`) plans a strategy's
spin; the follower (:mod:`follower`) follows commands given from outside (a policy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can

from kerchief.control.kinematics import joints_from_encoder_angles, tendon_displacements_m
from kerchief.control.limits import (
    ClampCounters,
    MotorRateLimiter,
    WristLimits,
    clip_tendon_box,
)
from kerchief.control.protocol import AXIS_STATE_IDLE, WristProtocol
from kerchief.errors import ConfigError, SafetyStop
from kerchief.types import WristGeometry

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = 500.0
    approach_s: float = 0.5
    encoder_timeout_s: float = 0.02
    startup_timeout_s: float = 0.5
    integral_gain_per_s: float = 2.0
    integral_limit_m: float = 0.001
    polar_gain_per_s: float = 3.0
    beta_correction_max_deg: float = 5.0
    alpha_correction_max_rad: float = 0.5
    low_level: bool = True
    steady_window_periods: float = 2.0
    steady_window_max_s: float = 2.0
    steady_tolerance: float = 0.05
    steady_check_every: int = 25
    motor_zero_rev: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": (self.rate_hz, 1.0, 10000.0),
            "approach_s": (self.approach_s, 0.0, 60.0),
            "encoder_timeout_s": (self.encoder_timeout_s, 1e-4, 10.0),
            "startup_timeout_s": (self.startup_timeout_s, 1e-4, 60.0),
            "integral_gain_per_s": (self.integral_gain_per_s, 0.0, 1000.0),
            "integral_limit_m": (self.integral_limit_m, 0.0, 0.01),
            "polar_gain_per_s": (self.polar_gain_per_s, 0.0, 1000.0),
            "beta_correction_max_deg": (self.beta_correction_max_deg, 0.0, 30.0),
            "alpha_correction_max_rad": (self.alpha_correction_max_rad, 0.0, math.pi),
            "steady_window_periods": (self.steady_window_periods, 0.5, 100.0),
            "steady_window_max_s": (self.steady_window_max_s, 0.01, 60.0),
            "steady_tolerance": (self.steady_tolerance, 1e-4, 1.0),
        }
        for name, (value, lo, hi) in checks.items():
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ConfigError(f"controller {name}={value!r} is outside [{lo}, {hi}]")
        if self.steady_check_every < 1:
            raise ConfigError("controller steady_check_every must be >= 1")


class MotorLoop:
    """Base of the controllers: subclasses give :meth:`_target` (tendon displacements, m)."""

    running_mode = "running"  # the mode once started

    def __init__(
        self,
        bus: can.BusABC,
        protocol: WristProtocol | None = None,
        geometry: WristGeometry | None = None,
        limits: WristLimits | None = None,
        config: ControllerConfig | None = None,
        start_t_ns: int = 0,
    ) -> None:
        self.bus = bus
        self.protocol = protocol or WristProtocol()
        self.geometry = geometry or WristGeometry()
        self.limits = limits or WristLimits()
        self.limits.check_against(self.geometry)
        self.config = config or ControllerConfig()
        self.start_t_ns = int(start_t_ns)
        self.dt_s = 1.0 / self.config.rate_hz
        g, lim, zero = self.geometry, self.limits, self.config.motor_zero_rev
        self._rev_per_m = 1.0 / (TWO_PI * g.spool_radius_m)
        travel_rev = lim.tendon_travel_m * self._rev_per_m
        self.motors = [
            MotorRateLimiter(
                z - travel_rev, z + travel_rev, lim.motor_velocity_rev_s, lim.motor_accel_rev_s2
            )
            for z in zero
        ]
        self.counters = ClampCounters()
        self.mode = "waiting"  # -> running_mode (and the subclass's others) ; "stopped"
        self.commands_sent = 0
        self.encoder_frames = 0
        self.cycles = 0
        self.stop_reason: str | None = None
        self._t0_ns: int | None = None  # first step
        self._t_start_ns: int | None = None  # first command
        self._last_encoder_ns: int | None = None
        self._meas = None  # (alpha, beta) from the encoders
        self._motor_pos = [None, None]
        self._needs_estimates = all(self.protocol.has_role(f"motor_pos_{i}") for i in (1, 2))
        self._l_start = (0.0, 0.0)

    # -- bus ----------------------------------------------------------------------------------
    def limit_counts(self) -> dict:
        """How often each limit clipped a command, over how many control cycles."""
        return {"cycles": self.cycles, "clamps": self.counters.as_dict()}

    def _read_bus(self, t_ns: int) -> None:
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            values = self.protocol.decode(msg)
            if values is None:
                continue
            if "joint_1" in values:
                self._meas = joints_from_encoder_angles(values["joint_1"], values["joint_2"])
                self._last_encoder_ns = t_ns
                self.encoder_frames += 1
            for i in range(2):
                if f"motor_pos_{i + 1}" in values:
                    self._motor_pos[i] = values[f"motor_pos_{i + 1}"]

    def _send_commands(self, t_ns: int, positions, velocities) -> None:
        stamp = (self.start_t_ns + t_ns) / 1e9
        for i in range(2):
            roles = {f"motor_cmd_{i + 1}": positions[i]}
            if self.protocol.has_role(f"motor_vel_ff_{i + 1}"):
                roles[f"motor_vel_ff_{i + 1}"] = velocities[i]
            self.bus.send(self.protocol.encode(roles, stamp))
            self.commands_sent += 1

    def stop(self, t_ns: int, reason: str) -> None:
        """Send IDLE to both motors (where the protocol can) and raise SafetyStop."""
        self.mode = "stopped"
        self.stop_reason = reason
        stamp = (self.start_t_ns + t_ns) / 1e9
        for i in (1, 2):
            if self.protocol.has_role(f"axis_request_{i}"):
                self.bus.send(self.protocol.encode({f"axis_request_{i}": AXIS_STATE_IDLE}, stamp))
        raise SafetyStop(f"wrist stopped at t={t_ns / 1e9:.3f} s: {reason}")

    # -- one cycle ------------------------------------------------------------------------------
    def step(self, t_ns: int) -> None:
        if self.mode == "stopped":
            raise SafetyStop(f"the controller is stopped ({self.stop_reason})")
        self.cycles += 1
        if self._t0_ns is None:
            self._t0_ns = t_ns
        self._read_bus(t_ns)
        if self.mode == "waiting":
            self._try_start(t_ns)
            return
        if (t_ns - self._last_encoder_ns) / 1e9 > self.config.encoder_timeout_s:
            self.stop(
                t_ns, f"no joint-encoder frame for more than {self.config.encoder_timeout_s} s"
            )
        hits: set[str] = set()
        target = clip_tendon_box(self._target(t_ns, hits), self.limits.tendon_travel_m, hits)
        positions, velocities = [], []
        for i in range(2):
            p, v = self.motors[i].step(
                self.config.motor_zero_rev[i] + target[i] * self._rev_per_m, self.dt_s, hits
            )
            positions.append(p)
            velocities.append(v)
        self.counters.record(hits)
        self._send_commands(t_ns, positions, velocities)
        self._after_command(t_ns)

    def _target(self, t_ns: int, hits: set[str]) -> tuple[float, float]:
        """The tendon displacements (m) wanted at ``t_ns``; add clipped limits to ``hits``."""
        raise NotImplementedError

    def _after_command(self, t_ns: int) -> None:
        """Called after each cycle's commands went out."""

    def _try_start(self, t_ns: int) -> None:
        have_motors = not self._needs_estimates or None not in self._motor_pos
        if self._meas is not None and have_motors:
            zero = self.config.motor_zero_rev
            if self._needs_estimates:
                start = [self._motor_pos[i] for i in range(2)]
            else:
                l_r, l_p = tendon_displacements_m(*self._meas, self.geometry)
                start = [
                    zero[0] + float(l_r) * self._rev_per_m,
                    zero[1] + float(l_p) * self._rev_per_m,
                ]
            for i in range(2):
                m = self.motors[i]
                if not m.lo <= start[i] <= m.hi:
                    self.stop(
                        t_ns, f"motor {i + 1} starts at {start[i]:.4f} rev, outside its travel"
                    )
                m.reset(start[i])
            self._l_start = tuple((start[i] - zero[i]) / self._rev_per_m for i in range(2))
            self._t_start_ns = t_ns
            self.mode = self.running_mode
        elif (t_ns - self._t0_ns) / 1e9 > self.config.startup_timeout_s:
            self.stop(t_ns, f"no encoder frames within {self.config.startup_timeout_s} s of start")
