"""The hierarchical wrist controller (paper, Fig. 3), one :meth:`step` per control cycle.

High level (initiation): plans the approach from the rest pose to the strategy's first
pose (a smooth-step blend in tendon space over ``approach_s``), then turns the strategy's
R(t), phi(t) into the reference alpha, beta (:mod:`joint_commands`) and regulates it
kinematically with the joint encoders: bounded integrals on the bend error (beta) and the
phase error (alpha) remove the amplitude and phase errors of the spinning circle (tendon
compliance, motor lag), and a bounded integral on the tendon error removes static tendon
offsets (stretch, pretension imbalance). The reference goes on the bus too
(``Wrist_Reference``) so a log holds what the fingertip was asked to do.

Low level (steady spin): once the spin is steady the command is just two quadrature
sinusoids on the motors, A sin(theta - phase), A cos(theta - phase), with the amplitude,
frequency and phase frozen from the high level at the switch (continuous at the switch).

Steady spin is detected when (a) the strategy's own drive has become a constant circle —
its radius and angular speed are the same at 9 instants over the last window — and
(b) the fingertip radius measured by the encoders over that window stays within
``steady_tolerance`` of the reference (spread and mean). The window is
``steady_window_periods`` spin periods, at most ``steady_window_max_s``. If the measured
radius later leaves 3x that band the controller falls back to the high level.

Every command passes :mod:`limits` (counted when it clips). No joint-encoder frame for
``encoder_timeout_s`` (or none at all within ``startup_timeout_s``) sends Set_Axis_State
IDLE to both motors and raises :class:`SafetyStop`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from kerchief.control.joint_commands import joint_commands
from kerchief.control.kinematics import (
    fingertip_radius_m,
    joint_angles_from_tendons,
    joints_from_encoder_angles,
    tendon_displacements_m,
    wrap_angle_rad,
)
from kerchief.control.limits import ClampCounters, MotorRateLimiter, WristLimits
from kerchief.control.protocol import AXIS_STATE_IDLE, CONTROLLER_MODES, WristProtocol
from kerchief.control.strategies import Strategy
from kerchief.errors import ConfigError, SafetyStop
from kerchief.types import WristGeometry

TWO_PI = 2.0 * math.pi
SATURATION_NAMES = ("beta_correction", "alpha_correction", "tendon_integral")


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


class HierarchicalController:
    """Drive the wrist on ``bus`` along ``strategy``; call :meth:`step` at ``rate_hz``."""

    def __init__(
        self,
        strategy: Strategy,
        bus: can.BusABC,
        protocol: WristProtocol | None = None,
        geometry: WristGeometry | None = None,
        limits: WristLimits | None = None,
        config: ControllerConfig | None = None,
        start_t_ns: int = 0,
    ) -> None:
        if not isinstance(strategy, Strategy):
            raise ConfigError(f"strategy must be a Strategy, got {type(strategy).__name__}")
        self.strategy = strategy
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
        # control cycles a bounded correction spent at its bound (it could not correct more)
        self.saturated = dict.fromkeys(SATURATION_NAMES, 0)
        self.mode = "waiting"  # -> "high" -> "low" (and back) ; "stopped"
        self.commands_sent = 0
        self.encoder_frames = 0
        self.cycles = 0
        self.switched_at_s: float | None = None
        self.fallbacks = 0
        self.stop_reason: str | None = None
        self._t0_ns: int | None = None  # first step
        self._t_start_ns: int | None = None  # first command
        self._last_encoder_ns: int | None = None
        self._meas = None  # (alpha, beta) from the encoders
        self._motor_pos = [None, None]
        self._needs_estimates = all(self.protocol.has_role(f"motor_pos_{i}") for i in (1, 2))
        self._integral = [0.0, 0.0]
        self._beta_corr = 0.0
        self._alpha_corr = 0.0
        self._ref_seq = 0
        self._has_reference = self.protocol.has_role("cmd_alpha") and self.protocol.has_role(
            "cmd_beta"
        )
        self._l_start = (0.0, 0.0)
        self._window: deque[float] = deque()
        self._low = None  # (t_switch_s, phase0, omega, amplitude_m)
        self._low_reference = (0.0, 0.0)

    # -- bus ----------------------------------------------------------------------------------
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

    def _send_reference(self, t_ns: int, alpha: float, beta: float) -> None:
        if not self._has_reference:
            return
        roles = {"cmd_alpha": float(wrap_angle_rad(alpha)), "cmd_beta": beta}
        if self.protocol.has_role("controller_mode"):
            roles["controller_mode"] = CONTROLLER_MODES[self.mode]
        self.bus.send(self.protocol.encode(roles, (self.start_t_ns + t_ns) / 1e9))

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
        if self.mode == "low":
            target = self._low_level_target(t_ns)
        else:
            target = self._high_level_target(t_ns, hits)
        target = self._clip_tendon_box(target, hits)
        positions, velocities = [], []
        for i in range(2):
            p, v = self.motors[i].step(
                self.config.motor_zero_rev[i] + target[i] * self._rev_per_m, self.dt_s, hits
            )
            positions.append(p)
            velocities.append(v)
        self.counters.record(hits)
        self._send_commands(t_ns, positions, velocities)
        if self.config.low_level and self.cycles % self.config.steady_check_every == 0:
            self._update_level(t_ns)
        else:
            self._window.append(float(fingertip_radius_m(self._meas[1], self.geometry)))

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
            self.mode = "high"
        elif (t_ns - self._t0_ns) / 1e9 > self.config.startup_timeout_s:
            self.stop(t_ns, f"no encoder frames within {self.config.startup_timeout_s} s of start")

    def limit_counts(self) -> dict:
        """How often each limit clipped a command and each correction sat at its bound."""
        return {
            "cycles": self.cycles,
            "clamps": self.counters.as_dict(),
            "saturated_cycles": dict(self.saturated),
        }

    def strategy_time_s(self, t_ns: int) -> float:
        """Strategy time: controller time since the first command minus the approach."""
        return (t_ns - self._t_start_ns) / 1e9 - self.config.approach_s

    def _reference(self, tau: float, hits: set[str]) -> tuple[float, float]:
        """The high level's (alpha, beta) reference at strategy time ``tau``."""
        alpha, beta, clipped = joint_commands(
            self.strategy, max(tau, 0.0), self.geometry, self.limits.beta_max_rad
        )
        if bool(clipped):
            hits.add("joint_range")
        if tau >= 0:
            return float(alpha), float(beta)
        # approach: smooth-step from the rest pose to the strategy's first pose, in tendon space
        l_first = tendon_displacements_m(alpha, beta, self.geometry)
        s = 1.0 + tau / self.config.approach_s
        s = s * s * (3 - 2 * s)
        l_r, l_p = ((1 - s) * self._l_start[i] + s * float(l_first[i]) for i in range(2))
        a, b = joint_angles_from_tendons(l_r, l_p, self.geometry)
        return float(a), float(b)

    def _high_level_target(self, t_ns: int, hits: set[str]) -> tuple[float, float]:
        tau = self.strategy_time_s(t_ns)
        alpha_ref, beta_ref = self._reference(tau, hits)
        self._send_reference(t_ns, alpha_ref, beta_ref)
        cfg, dt = self.config, self.dt_s
        a_meas, b_meas = float(self._meas[0]), float(self._meas[1])
        if tau >= 0:  # polar regulation of the spinning circle: bend and phase
            cap_b = math.radians(cfg.beta_correction_max_deg)
            self._beta_corr += cfg.polar_gain_per_s * (beta_ref - b_meas) * dt
            self._beta_corr = min(max(self._beta_corr, -cap_b), cap_b)
            self.saturated["beta_correction"] += abs(self._beta_corr) >= cap_b
            if b_meas > math.radians(1.0) and beta_ref > math.radians(1.0):  # alpha is defined
                err = float(wrap_angle_rad(alpha_ref - a_meas))
                cap_a = cfg.alpha_correction_max_rad
                self._alpha_corr = min(
                    max(self._alpha_corr + cfg.polar_gain_per_s * err * dt, -cap_a), cap_a
                )
                self.saturated["alpha_correction"] += abs(self._alpha_corr) >= cap_a
        beta_cmd = beta_ref + self._beta_corr
        if beta_cmd > self.limits.beta_max_rad:
            beta_cmd = self.limits.beta_max_rad
            hits.add("joint_range")
        beta_cmd = max(beta_cmd, 0.0)
        l_ref = tendon_displacements_m(alpha_ref + self._alpha_corr, beta_cmd, self.geometry)
        l_meas = tendon_displacements_m(a_meas, b_meas, self.geometry)
        l_want = tendon_displacements_m(alpha_ref, beta_ref, self.geometry)
        k, cap = cfg.integral_gain_per_s, cfg.integral_limit_m
        target = []
        for i in range(2):
            err = float(l_want[i]) - float(l_meas[i])
            self._integral[i] = min(max(self._integral[i] + k * err * dt, -cap), cap)
            target.append(float(l_ref[i]) + self._integral[i])
        self.saturated["tendon_integral"] += max(abs(v) for v in self._integral) >= cap > 0
        return target[0], target[1]

    def _low_level_target(self, t_ns: int) -> tuple[float, float]:
        t_switch, phase0, omega, amp = self._low
        dt = t_ns / 1e9 - t_switch
        alpha_ref, beta_ref = self._low_reference
        self._send_reference(t_ns, alpha_ref + omega * dt, beta_ref)
        phase = phase0 + omega * dt
        th = self.geometry.theta_rad
        return (
            amp * math.sin(th - phase) + self._integral[0],
            amp * math.cos(th - phase) + self._integral[1],
        )

    def _clip_tendon_box(self, target, hits: set[str]) -> tuple[float, float]:
        # Scale radially (keeps the bending plane alpha) so both tendons fit their travel.
        travel = self.limits.tendon_travel_m
        peak = max(abs(target[0]), abs(target[1]))
        if peak > travel:
            hits.add("tendon_travel")
            s = travel / peak
            return target[0] * s, target[1] * s
        return target[0], target[1]

    def _update_level(self, t_ns: int) -> None:
        r_meas = float(fingertip_radius_m(self._meas[1], self.geometry))
        self._window.append(r_meas)
        tau = self.strategy_time_s(t_ns)
        s = self.strategy
        if tau <= 0:
            return
        speed = float(s.speed_rad_s(tau))
        period = TWO_PI / abs(speed) if speed else math.inf
        window_s = min(self.config.steady_window_periods * period, self.config.steady_window_max_s)
        n = max(2, round(window_s / self.dt_s))
        while len(self._window) > n:
            self._window.popleft()
        if len(self._window) < n:
            return
        r_ref = min(
            float(s.radius_m(tau)),
            float(fingertip_radius_m(self.limits.beta_max_rad, self.geometry)),
        )
        r = np.fromiter(self._window, float)
        tol = self.config.steady_tolerance
        spread = (r.max() - r.min()) / max(r_ref, 1e-9)
        if self.mode == "low":
            if spread > 3 * tol or abs(r.mean() - r_ref) > 3 * tol * r_ref:
                self.mode = "high"
                self.fallbacks += 1
            return
        if tau - window_s < s.settle_time_s:
            return
        probe = np.linspace(tau - window_s, tau, 9)
        radii, speeds = s.radius_m(probe), s.speed_rad_s(probe)
        constant = np.ptp(radii) <= 1e-6 * max(r_ref, 1e-9) and np.ptp(speeds) <= 1e-4 * abs(speed)
        if constant and speed != 0 and spread < tol and abs(r.mean() - r_ref) < tol * r_ref:
            alpha, beta, _ = joint_commands(s, tau, self.geometry, self.limits.beta_max_rad)
            beta_cmd = min(max(float(beta) + self._beta_corr, 0.0), self.limits.beta_max_rad)
            amp = self.geometry.w_m * math.sin(beta_cmd)
            # the next cycle is one dt later: start the sinusoids from there
            self._low = (t_ns / 1e9, float(alpha) + self._alpha_corr, speed, amp)
            self._low_reference = (float(alpha), float(beta))
            self.mode = "low"
            if self.switched_at_s is None:
                self.switched_at_s = (t_ns - self._t_start_ns) / 1e9
