"""A simulated wrist that answers on a python-can bus, so the controller runs with no hardware.

Two ODrive-like motors in position control (position loop with velocity feed-forward, a
first-order velocity loop, a velocity limit), tendons as spring-dampers between spool and
joint with a static stretch (pretension imbalance), a hard joint stop, and the two subchain
encoders with Gaussian noise and quantisation. Time is simulated: :meth:`advance_to`
integrates up to a given integer-nanosecond time and sends what the hardware would have
sent by then, stamped with that time, so a run can go faster than real time and is
reproducible for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from kerchief.control.kinematics import (
    encoder_angles_rad,
    joint_angles_from_tendons,
)
from kerchief.control.protocol import AXIS_STATE_CLOSED_LOOP, AXIS_STATE_IDLE, WristProtocol
from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class WristDynamics:
    pos_gain_per_s: float = 40.0  # ODrive pos_gain [(rev/s)/rev]
    vel_time_constant_s: float = 0.002  # closed velocity loop, first order
    motor_vel_limit_rev_s: float = 40.0
    tendon_natural_hz: float = 30.0
    tendon_damping_ratio: float = 0.4
    tendon_stretch_m: tuple[float, float] = (2e-4, -1e-4)
    joint_stop_deg: float = 89.0
    encoder_noise_rad: float = 2e-4
    encoder_bits: int = 14
    encoder_rate_hz: float = 500.0
    encoder_drop_probability: float = 0.0
    encoders_fail_after_s: float | None = None  # fault injection: encoders go silent
    estimates_rate_hz: float = 100.0
    heartbeat_rate_hz: float = 10.0
    substep_hz: float = 4000.0

    def __post_init__(self) -> None:
        positive = (
            "pos_gain_per_s",
            "vel_time_constant_s",
            "motor_vel_limit_rev_s",
            "tendon_natural_hz",
            "encoder_rate_hz",
            "estimates_rate_hz",
            "heartbeat_rate_hz",
            "substep_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"wrist dynamics {name} must be positive, got {value!r}")
        if not 0 <= self.encoder_drop_probability < 1:
            raise ConfigError("wrist dynamics encoder_drop_probability must be in [0, 1)")
        if not (math.isfinite(self.encoder_noise_rad) and self.encoder_noise_rad >= 0):
            raise ConfigError("wrist dynamics encoder_noise_rad must be >= 0")
        if not 4 <= self.encoder_bits <= 24:
            raise ConfigError("wrist dynamics encoder_bits must be in 4..24")
        if 2 * math.pi * self.tendon_natural_hz / self.substep_hz > 0.5:
            raise ConfigError("wrist dynamics substep_hz is too low for the tendon stiffness")


class SimulatedWrist:
    """The wrist's bus-side behaviour; call :meth:`advance_to` with increasing times."""

    def __init__(
        self,
        bus: can.BusABC,
        protocol: WristProtocol | None = None,
        geometry: WristGeometry | None = None,
        dynamics: WristDynamics | None = None,
        seed: int = 0,
        start_t_ns: int = 0,
        motor_zero_rev: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.bus = bus
        self.protocol = protocol or WristProtocol()
        self.geometry = geometry or WristGeometry()
        self.dyn = dynamics or WristDynamics()
        self.rng = np.random.default_rng(seed)
        self.start_t_ns = int(start_t_ns)
        self.zero = tuple(float(z) for z in motor_zero_rev)
        self.t_ns = 0  # simulated time since start
        self.p = list(self.zero)  # motor positions [rev]
        self.v = [0.0, 0.0]  # motor velocities [rev/s]
        self.l = [0.0, 0.0]  # joint-side tendon displacements [m]
        self.ldot = [0.0, 0.0]
        self.input_pos = list(self.zero)
        self.vel_ff = [0.0, 0.0]
        self.axis_state = [AXIS_STATE_CLOSED_LOOP, AXIS_STATE_CLOSED_LOOP]
        self.sequence = 0
        self.frames_sent = {"encoder": 0, "estimates": 0, "heartbeat": 0, "dropped": 0}
        self._next = {"encoder": 0, "estimates": 0, "heartbeat": 0}
        self._period_ns = {
            "encoder": round(1e9 / self.dyn.encoder_rate_hz),
            "estimates": round(1e9 / self.dyn.estimates_rate_hz),
            "heartbeat": round(1e9 / self.dyn.heartbeat_rate_hz),
        }
        self._ids = {self.protocol.frame_id(f"motor_cmd_{i + 1}"): i for i in range(2)}
        self._request_ids = {}
        for i in range(2):
            if self.protocol.has_role(f"axis_request_{i + 1}"):
                self._request_ids[self.protocol.frame_id(f"axis_request_{i + 1}")] = i
        self._estimate_ids = {}
        for i in range(2):
            if self.protocol.has_role(f"motor_pos_{i + 1}"):
                self._estimate_ids[self.protocol.frame_id(f"motor_pos_{i + 1}")] = i
        self._rod = 2 * math.pi * self.geometry.spool_radius_m  # metres of tendon per rev
        self._stop = self.geometry.w_m * math.sin(math.radians(self.dyn.joint_stop_deg))

    # -- truth, for tests and the synthetic twin ------------------------------------------
    def joint_angles_rad(self) -> tuple[float, float]:
        a, b = joint_angles_from_tendons(self.l[0], self.l[1], self.geometry)
        return float(a), float(b)

    # -- bus side ---------------------------------------------------------------------------
    def _receive(self) -> None:
        while True:
            msg = self.bus.recv(timeout=0)
            if msg is None:
                return
            if msg.is_remote_frame and msg.arbitration_id in self._estimate_ids:
                self._send_estimates(self._estimate_ids[msg.arbitration_id])
                continue
            values = self.protocol.decode(msg)
            if values is None:
                continue
            for i in range(2):
                if f"motor_cmd_{i + 1}" in values:
                    self.input_pos[i] = values[f"motor_cmd_{i + 1}"]
                    self.vel_ff[i] = values.get(f"motor_vel_ff_{i + 1}", 0.0)
                if f"axis_request_{i + 1}" in values:
                    state = int(values[f"axis_request_{i + 1}"])
                    if state in (AXIS_STATE_IDLE, AXIS_STATE_CLOSED_LOOP):
                        self.axis_state[i] = state
                        self.input_pos[i], self.vel_ff[i] = self.p[i], 0.0

    def _stamp(self) -> float:
        return (self.start_t_ns + self.t_ns) / 1e9

    def _send_estimates(self, i: int) -> None:
        roles = {f"motor_pos_{i + 1}": self.p[i]}
        if self.protocol.has_role(f"motor_vel_{i + 1}"):
            roles[f"motor_vel_{i + 1}"] = self.v[i]
        self.bus.send(self.protocol.encode(roles, self._stamp()))
        self.frames_sent["estimates"] += 1

    def _send_encoders(self) -> None:
        self.sequence = (self.sequence + 1) % 256
        if (
            self.dyn.encoders_fail_after_s is not None
            and self.t_ns >= self.dyn.encoders_fail_after_s * 1e9
        ):
            return
        if (
            self.dyn.encoder_drop_probability
            and self.rng.random() < self.dyn.encoder_drop_probability
        ):
            self.frames_sent["dropped"] += 1
            return
        alpha, beta = joint_angles_from_tendons(self.l[0], self.l[1], self.geometry)
        q1, q2 = encoder_angles_rad(alpha, beta)
        noise = (
            self.rng.normal(0.0, self.dyn.encoder_noise_rad, 2)
            if self.dyn.encoder_noise_rad
            else (0, 0)
        )
        res = TWO_PI / (1 << self.dyn.encoder_bits)
        values = {
            "joint_1": round((float(q1) + noise[0]) / res) * res,
            "joint_2": round((float(q2) + noise[1]) / res) * res,
        }
        if self.protocol.has_role("encoder_sequence"):
            values["encoder_sequence"] = self.sequence
        self.bus.send(self.protocol.encode(values, self._stamp()))
        self.frames_sent["encoder"] += 1

    def _send_heartbeats(self) -> None:
        for i in range(2):
            if self.protocol.has_role(f"axis_state_{i + 1}"):
                self.bus.send(
                    self.protocol.encode({f"axis_state_{i + 1}": self.axis_state[i]}, self._stamp())
                )
                self.frames_sent["heartbeat"] += 1

    # -- physics ----------------------------------------------------------------------------
    def _substep(self, h: float) -> None:
        d = self.dyn
        decay = 1.0 - math.exp(-h / d.vel_time_constant_s)
        w = TWO_PI * d.tendon_natural_hz
        for i in range(2):
            if self.axis_state[i] == AXIS_STATE_CLOSED_LOOP:
                vel_sp = d.pos_gain_per_s * (self.input_pos[i] - self.p[i]) + self.vel_ff[i]
                vel_sp = min(max(vel_sp, -d.motor_vel_limit_rev_s), d.motor_vel_limit_rev_s)
            else:
                vel_sp = 0.0  # idle: the motor coasts to rest, tendons go slack-ish
            self.v[i] += (vel_sp - self.v[i]) * decay
            self.p[i] += self.v[i] * h
            l_motor = (self.p[i] - self.zero[i]) * self._rod - d.tendon_stretch_m[i]
            acc = w * w * (l_motor - self.l[i]) + 2 * d.tendon_damping_ratio * w * (
                self.v[i] * self._rod - self.ldot[i]
            )
            self.ldot[i] += acc * h
            self.l[i] += self.ldot[i] * h
        radial = math.hypot(self.l[0], self.l[1])
        if radial > self._stop:  # hard joint stop: project back, drop the outward speed
            ux, uy = self.l[0] / radial, self.l[1] / radial
            self.l[0], self.l[1] = ux * self._stop, uy * self._stop
            out = self.ldot[0] * ux + self.ldot[1] * uy
            if out > 0:
                self.ldot[0] -= out * ux
                self.ldot[1] -= out * uy

    def advance_to(self, t_ns: int) -> None:
        """Take the commands waiting on the bus, integrate to ``t_ns``, send what is due."""
        if t_ns < self.t_ns:
            raise ConfigError(f"simulated time cannot go back ({t_ns} < {self.t_ns} ns)")
        self._receive()
        span_s = (t_ns - self.t_ns) / 1e9
        n = max(1, math.ceil(span_s * self.dyn.substep_hz - 1e-9)) if span_s > 0 else 0
        for _ in range(n):
            self._substep(span_s / n)
        self.t_ns = t_ns
        for kind, send in (
            ("encoder", self._send_encoders),
            ("estimates", lambda: [self._send_estimates(i) for i in self._estimate_ids.values()]),
            ("heartbeat", self._send_heartbeats),
        ):
            if t_ns >= self._next[kind]:
                send()
                period = self._period_ns[kind]
                self._next[kind] = (t_ns // period + 1) * period
