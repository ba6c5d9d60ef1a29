"""A simulated wrist that answers on a python-can bus, so the controller runs with no hardware.

Two ODrive-like motors in position control (position loop with velocity feed-forward, a
first-order velocity loop, velocity and torque limits), tendons as compliant
spring-dampers between spool and joint with a static stretch (pretension imbalance) and
backlash (play) at the spool, Coulomb and viscous friction at the joint, a hard joint stop,
and the two subchain encoders with Gaussian noise and quantisation (the motor encoders'
estimates are quantised to their counts per revolution too). The bus itself has latency
and jitter both ways: a command takes effect, and a frame reaches the controller,
``can_latency_ms`` plus a half-normal ``can_jitter_ms`` after it was sent. Time is
simulated: :meth:`advance_to` integrates up to a given integer-nanosecond time and sends
what the hardware would have delivered by then, stamped with its delivery time, so a run
can go faster than real time and is reproducible for a seed. docs/wrist.md gives the
defaults and what they measure (accel strategy: ~2.9 mm RMSE, the paper's hardware 2.88).
"""

from __future__ import annotations

import heapq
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
    """The wrist as hardware; defaults are the twin's (docs/wrist.md, measured there)."""

    pos_gain_per_s: float = 40.0  # ODrive pos_gain [(rev/s)/rev]
    vel_time_constant_s: float = 0.002  # closed velocity loop, first order
    motor_vel_limit_rev_s: float = 40.0
    motor_torque_limit_nm: float = 1.5  # the velocity loop's torque is clipped to this
    rotor_inertia_kgm2: float = 1.2e-4  # rotor + spool: torque limit / inertia = accel limit
    motor_cpr: int = 8192  # motor encoder counts per revolution (estimates quantised)
    tendon_natural_hz: float = 20.0  # tendon compliance: spool-to-joint spring
    tendon_damping_ratio: float = 0.4
    tendon_stretch_m: tuple[float, float] = (2e-4, -1e-4)
    backlash_m: float = 1.5e-4  # play between spool and tendon (full width)
    coulomb_mps2: float = 10.0  # joint Coulomb friction, as a deceleration of the tendon
    viscous_per_s: float = 8.0  # joint viscous friction [1/s]
    friction_smoothing_mps: float = 1e-3  # tanh width of the Coulomb sign
    joint_stop_deg: float = 89.0
    encoder_noise_rad: float = 2e-4
    encoder_bits: int = 14
    encoder_rate_hz: float = 500.0
    encoder_drop_probability: float = 0.0
    encoders_fail_after_s: float | None = None  # fault injection: encoders go silent
    estimates_rate_hz: float = 100.0
    heartbeat_rate_hz: float = 10.0
    can_latency_ms: float = 0.25  # bus latency each way (arbitration, transceivers, driver)
    can_jitter_ms: float = 0.15  # std of a half-normal extra delay
    substep_hz: float = 4000.0

    def __post_init__(self) -> None:
        positive = (
            "pos_gain_per_s",
            "vel_time_constant_s",
            "motor_vel_limit_rev_s",
            "motor_torque_limit_nm",
            "rotor_inertia_kgm2",
            "tendon_natural_hz",
            "friction_smoothing_mps",
            "encoder_rate_hz",
            "estimates_rate_hz",
            "heartbeat_rate_hz",
            "substep_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0):
                raise ConfigError(f"wrist dynamics {name} must be positive, got {value!r}")
        bounded = {
            "tendon_damping_ratio": (0.0, 10.0),
            "backlash_m": (0.0, 0.01),
            "coulomb_mps2": (0.0, 1000.0),
            "viscous_per_s": (0.0, 1000.0),
            "encoder_noise_rad": (0.0, 0.1),
            "can_latency_ms": (0.0, 100.0),
            "can_jitter_ms": (0.0, 100.0),
        }
        for name, (lo, hi) in bounded.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not (math.isfinite(value) and lo <= value <= hi):
                raise ConfigError(f"wrist dynamics {name}={value!r} is outside [{lo}, {hi}]")
        if not 0 <= self.encoder_drop_probability < 1:
            raise ConfigError("wrist dynamics encoder_drop_probability must be in [0, 1)")
        if not 4 <= self.encoder_bits <= 24:
            raise ConfigError("wrist dynamics encoder_bits must be in 4..24")
        if not 16 <= self.motor_cpr <= 1 << 24:
            raise ConfigError("wrist dynamics motor_cpr must be in 16..2^24")
        if 2 * math.pi * self.tendon_natural_hz / self.substep_hz > 0.5:
            raise ConfigError("wrist dynamics substep_hz is too low for the tendon stiffness")

    @property
    def motor_accel_limit_rev_s2(self) -> float:
        return self.motor_torque_limit_nm / self.rotor_inertia_kgm2 / TWO_PI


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
        self.play = [0.0, 0.0]  # spool-side end of the tendon, inside the backlash
        self.input_pos = list(self.zero)
        self.vel_ff = [0.0, 0.0]
        self.axis_state = [AXIS_STATE_CLOSED_LOOP, AXIS_STATE_CLOSED_LOOP]
        self.sequence = 0
        self._inbox: list[tuple[int, int, int, dict]] = []  # (due_ns, n, motor, values)
        self._outbox: list[tuple[int, int, can.Message]] = []  # (due_ns, n, message)
        self._queued = 0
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
    def _delay_ns(self) -> int:
        d = self.dyn
        jitter = abs(self.rng.normal(0.0, d.can_jitter_ms)) if d.can_jitter_ms > 0 else 0.0
        return round((d.can_latency_ms + jitter) * 1e6)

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
            sent_ns = round(msg.timestamp * 1e9) - self.start_t_ns
            due = max(sent_ns, self.t_ns) + self._delay_ns()  # when the motor acts on it
            for i in range(2):
                if f"motor_cmd_{i + 1}" in values or f"axis_request_{i + 1}" in values:
                    self._queued += 1
                    heapq.heappush(self._inbox, (due, self._queued, i, values))

    def _apply_due(self, t_ns: float) -> None:
        while self._inbox and self._inbox[0][0] <= t_ns:
            _, _, i, values = heapq.heappop(self._inbox)
            if f"motor_cmd_{i + 1}" in values:
                self.input_pos[i] = values[f"motor_cmd_{i + 1}"]
                self.vel_ff[i] = values.get(f"motor_vel_ff_{i + 1}", 0.0)
            if f"axis_request_{i + 1}" in values:
                state = int(values[f"axis_request_{i + 1}"])
                if state in (AXIS_STATE_IDLE, AXIS_STATE_CLOSED_LOOP):
                    self.axis_state[i] = state
                    self.input_pos[i], self.vel_ff[i] = self.p[i], 0.0

    def _send(self, values: dict[str, float]) -> None:
        """Queue a frame sampled now; it reaches the bus after the bus delay."""
        due = self.t_ns + self._delay_ns()
        self._queued += 1
        msg = self.protocol.encode(values, (self.start_t_ns + due) / 1e9)
        heapq.heappush(self._outbox, (due, self._queued, msg))

    def _flush(self) -> None:
        while self._outbox and self._outbox[0][0] <= self.t_ns:
            self.bus.send(heapq.heappop(self._outbox)[2])

    def _send_estimates(self, i: int) -> None:
        cpr = self.dyn.motor_cpr
        roles = {f"motor_pos_{i + 1}": round(self.p[i] * cpr) / cpr}
        if self.protocol.has_role(f"motor_vel_{i + 1}"):
            roles[f"motor_vel_{i + 1}"] = self.v[i]
        self._send(roles)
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
        self._send(values)
        self.frames_sent["encoder"] += 1

    def _send_heartbeats(self) -> None:
        for i in range(2):
            if self.protocol.has_role(f"axis_state_{i + 1}"):
                self._send({f"axis_state_{i + 1}": self.axis_state[i]})
                self.frames_sent["heartbeat"] += 1

    # -- physics ----------------------------------------------------------------------------
    def _substep(self, h: float) -> None:
        d = self.dyn
        decay = 1.0 - math.exp(-h / d.vel_time_constant_s)
        dv_max = d.motor_accel_limit_rev_s2 * h  # torque limit
        w = TWO_PI * d.tendon_natural_hz
        half_play = 0.5 * d.backlash_m
        for i in range(2):
            if self.axis_state[i] == AXIS_STATE_CLOSED_LOOP:
                vel_sp = d.pos_gain_per_s * (self.input_pos[i] - self.p[i]) + self.vel_ff[i]
                vel_sp = min(max(vel_sp, -d.motor_vel_limit_rev_s), d.motor_vel_limit_rev_s)
            else:
                vel_sp = 0.0  # idle: the motor coasts to rest, tendons go slack-ish
            self.v[i] += min(max((vel_sp - self.v[i]) * decay, -dv_max), dv_max)
            self.p[i] += self.v[i] * h
            l_motor = (self.p[i] - self.zero[i]) * self._rod - d.tendon_stretch_m[i]
            # backlash: the tendon's spool end follows the spool only once the play is taken up
            gap = l_motor - self.play[i]
            play_v = 0.0
            if abs(gap) > half_play:
                self.play[i] = l_motor - math.copysign(half_play, gap)
                play_v = self.v[i] * self._rod
            acc = w * w * (self.play[i] - self.l[i]) + 2 * d.tendon_damping_ratio * w * (
                play_v - self.ldot[i]
            )
            acc -= d.coulomb_mps2 * math.tanh(self.ldot[i] / d.friction_smoothing_mps)
            acc -= d.viscous_per_s * self.ldot[i]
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
        t0 = self.t_ns
        for j in range(n):
            self._apply_due(t0 + (t_ns - t0) * j / n)
            self._substep(span_s / n)
        self.t_ns = t_ns
        self._apply_due(t_ns)
        for kind, send in (
            ("encoder", self._send_encoders),
            ("estimates", lambda: [self._send_estimates(i) for i in self._estimate_ids.values()]),
            ("heartbeat", self._send_heartbeats),
        ):
            if t_ns >= self._next[kind]:
                send()
                period = self._period_ns[kind]
                self._next[kind] = (t_ns // period + 1) * period
        self._flush()
