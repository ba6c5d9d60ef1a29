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

The bus, the start from the encoders' pose, the limits (every command passes
:mod:`limits`, counted when it clips) and the safety stop are :class:`~kerchief.control.
motor_loop.MotorLoop`'s, shared with the policy follower.
"""

from __future__ import annotations

import math
from collections import deque

import can
import numpy as np

from kerchief.control.joint_commands import joint_commands
from kerchief.control.kinematics import (
    fingertip_radius_m,
    joint_angles_from_tendons,
    tendon_displacements_m,
    wrap_angle_rad,
)
from kerchief.control.limits import WristLimits
from kerchief.control.motor_loop import ControllerConfig, MotorLoop
from kerchief.control.protocol import CONTROLLER_MODES, WristProtocol
from kerchief.control.strategies import Strategy
from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

__all__ = ["ControllerConfig", "HierarchicalController"]

TWO_PI = 2.0 * math.pi
SATURATION_NAMES = ("beta_correction", "alpha_correction", "tendon_integral")


def strategy_reference(
    strategy: Strategy,
    tau: float,
    geometry: WristGeometry,
    beta_max_rad: float,
    l_start_m: tuple[float, float],
    approach_s: float,
) -> tuple[float, float, bool]:
    """(alpha, beta, clipped) the strategy asks for at strategy time ``tau``; before 0 (the
    approach) a smooth-step from the tendon displacements ``l_start_m`` to its first pose."""
    alpha, beta, clipped = joint_commands(strategy, max(tau, 0.0), geometry, beta_max_rad)
    if tau >= 0:
        return float(alpha), float(beta), bool(clipped)
    l_first = tendon_displacements_m(alpha, beta, geometry)
    s = 1.0 + tau / approach_s
    s = s * s * (3 - 2 * s)
    l_r, l_p = ((1 - s) * l_start_m[i] + s * float(l_first[i]) for i in range(2))
    a, b = joint_angles_from_tendons(l_r, l_p, geometry)
    return float(a), float(b), bool(clipped)


class HierarchicalController(MotorLoop):
    """Drive the wrist on ``bus`` along ``strategy``; call :meth:`step` at ``rate_hz``."""

    running_mode = "high"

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
        super().__init__(bus, protocol, geometry, limits, config or ControllerConfig(), start_t_ns)
        self.strategy = strategy
        self.switched_at_s: float | None = None
        self.fallbacks = 0
        self._integral = [0.0, 0.0]
        # control cycles a bounded correction spent at its bound (it could not correct more)
        self.saturated = dict.fromkeys(SATURATION_NAMES, 0)
        self._beta_corr = 0.0
        self._alpha_corr = 0.0
        self._ref_seq = 0
        self._has_reference = self.protocol.has_role("cmd_alpha") and self.protocol.has_role(
            "cmd_beta"
        )
        self._window: deque[float] = deque()
        self._low = None  # (t_switch_s, phase0, omega, amplitude_m)
        self._low_reference = (0.0, 0.0)

    def _send_reference(self, t_ns: int, alpha: float, beta: float) -> None:
        if not self._has_reference:
            return
        roles = {"cmd_alpha": float(wrap_angle_rad(alpha)), "cmd_beta": beta}
        if self.protocol.has_role("controller_mode"):
            roles["controller_mode"] = CONTROLLER_MODES[self.mode]
        self.bus.send(self.protocol.encode(roles, (self.start_t_ns + t_ns) / 1e9))

    # -- one cycle ------------------------------------------------------------------------------
    def _target(self, t_ns: int, hits: set[str]) -> tuple[float, float]:
        if self.mode == "low":
            return self._low_level_target(t_ns)
        return self._high_level_target(t_ns, hits)

    def _after_command(self, t_ns: int) -> None:
        if self.config.low_level and self.cycles % self.config.steady_check_every == 0:
            self._update_level(t_ns)
        else:
            self._window.append(float(fingertip_radius_m(self._meas[1], self.geometry)))

    def limit_counts(self) -> dict:
        """How often each limit clipped a command and each correction sat at its bound."""
        return {**super().limit_counts(), "saturated_cycles": dict(self.saturated)}

    def strategy_time_s(self, t_ns: int) -> float:
        """Strategy time: controller time since the first command minus the approach."""
        return (t_ns - self._t_start_ns) / 1e9 - self.config.approach_s

    def _reference(self, tau: float, hits: set[str]) -> tuple[float, float]:
        """The high level's (alpha, beta) reference at strategy time ``tau``."""
        alpha, beta, clipped = strategy_reference(
            self.strategy, tau, self.geometry, self.limits.beta_max_rad,
            self._l_start, self.config.approach_s,
        )  # fmt: skip
        if clipped:
            hits.add("joint_range")
        return alpha, beta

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
