"""Follow motor position commands given from outside the control loop (a policy).

A policy acts once per camera frame (30 Hz); the wrist is commanded every control cycle
(500 Hz). :meth:`CommandFollower.command` sets the next action: a motor position pair
[rev], reached at a given time. Between two actions the command moves along the arc
from the previous action to the new one in the motors' plane, about the motor zero: its
radius (the bend, w sin beta) and its angle (the bending plane alpha) change linearly in
time. A spinning wrist's motor commands lie on exactly such a circle (tendon
displacements are w sin beta (sin(theta - alpha), cos(theta - alpha))), so a steady spin
sampled at the camera rate is rebuilt as the circle it was; straight chords would cut its
radius by 9 % mid-step at 4 rev/s and 30 fps.

Every cycle's command then passes the limits of :class:`~kerchief.control.motor_loop.
MotorLoop` (tendon box, motor velocity and acceleration; counted in ``counters``), so the
wrist stays inside them whatever the policy sends.
"""

from __future__ import annotations

import math

import can

from kerchief.control.kinematics import wrap_angle_rad
from kerchief.control.limits import WristLimits
from kerchief.control.motor_loop import TWO_PI, ControllerConfig, MotorLoop
from kerchief.control.protocol import WristProtocol
from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

ZERO_RADIUS_REV = 1e-9  # below this an arc end has no angle: the path is radial


def arc_point(
    start: tuple[float, float], end: tuple[float, float], s: float
) -> tuple[float, float]:
    """The point a fraction ``s`` in [0, 1] along the arc from ``start`` to ``end`` about the
    origin (radius and angle linear in ``s``; the angle the short way round)."""
    r0, r1 = math.hypot(*start), math.hypot(*end)
    a0, a1 = math.atan2(start[1], start[0]), math.atan2(end[1], end[0])
    if r0 < ZERO_RADIUS_REV:
        a0 = a1
    if r1 < ZERO_RADIUS_REV:
        a1 = a0
    r = r0 + s * (r1 - r0)
    a = a0 + s * float(wrap_angle_rad(a1 - a0))
    return r * math.cos(a), r * math.sin(a)


class CommandFollower(MotorLoop):
    """Drive the wrist on ``bus`` toward the motor positions :meth:`command` sets."""

    running_mode = "following"

    def __init__(
        self,
        bus: can.BusABC,
        protocol: WristProtocol | None = None,
        geometry: WristGeometry | None = None,
        limits: WristLimits | None = None,
        config: ControllerConfig | None = None,
        start_t_ns: int = 0,
    ) -> None:
        super().__init__(bus, protocol, geometry, limits, config, start_t_ns)
        self._from_rev: tuple[float, float] | None = None  # relative to the motor zero
        self._to_rev: tuple[float, float] | None = None
        self._from_ns = self._to_ns = 0
        self._last_rev: tuple[float, float] | None = None  # the last cycle's wanted position
        self._last_ns = 0

    @property
    def started(self) -> bool:
        return self._t_start_ns is not None

    @property
    def start_rev(self) -> tuple[float, float]:
        """The motor positions [rev] the wrist started from (its pose at the first encoder
        frame); ConfigError before it started."""
        if not self.started:
            raise ConfigError("the wrist has not reported its pose yet")
        zero = self.config.motor_zero_rev
        return tuple(zero[i] + self._l_start[i] * self._rev_per_m for i in range(2))

    def command(self, target_rev: tuple[float, float], arrive_ns: int) -> None:
        """Move from where the command is now to ``target_rev`` (motor positions, rev), arriving
        at controller time ``arrive_ns``; the command holds there until the next one."""
        target = tuple(float(v) for v in target_rev)
        if len(target) != 2 or not all(math.isfinite(v) for v in target):
            raise ConfigError(f"a motor command takes 2 finite positions, got {target_rev!r}")
        zero = self.config.motor_zero_rev
        self._from_rev = self._last_rev
        self._from_ns = self._last_ns
        self._to_rev = (target[0] - zero[0], target[1] - zero[1])
        self._to_ns = int(arrive_ns)

    def _target(self, t_ns: int, hits: set[str]) -> tuple[float, float]:
        if self._last_rev is None:  # first cycle: hold the pose the wrist started from
            self._last_rev = tuple(v * self._rev_per_m for v in self._l_start)
        if self._to_rev is not None:
            if self._from_rev is None:
                self._from_rev, self._from_ns = self._last_rev, t_ns
            span = self._to_ns - self._from_ns
            s = 1.0 if span <= 0 else min(max((t_ns - self._from_ns) / span, 0.0), 1.0)
            self._last_rev = arc_point(self._from_rev, self._to_rev, s)
        self._last_ns = t_ns
        m_per_rev = TWO_PI * self.geometry.spool_radius_m
        return self._last_rev[0] * m_per_rev, self._last_rev[1] * m_per_rev
