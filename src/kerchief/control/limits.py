"""Hard limits on every wrist command, and the counters of how often they clip.

Four limits, applied in this order on every control cycle:

1. joint range: the commanded bend beta in [0, beta_max];
2. tendon travel: each tendon displacement |l| <= tendon_travel_m (the target is scaled
   radially so the bending plane alpha is kept);
3. motor velocity |dp/dt| <= motor_velocity_rev_s;
4. motor acceleration |d2p/dt2| <= motor_accel_rev_s2.

The rate limiter also keeps a braking invariant: from every command the motor can still
stop inside the tendon travel while decelerating at the acceleration limit, so limits 2-4
hold together for *any* target sequence. Because the tendon box is required to lie inside
the disc of radius w sin(beta_max), no motor command can bend the wrist past beta_max
either, however the two motors lag their targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

# ODrive CANSimple carries vel_ff as int16 x 0.001 rev/s.
MAX_VEL_FF_REV_S = 32.0

LIMIT_NAMES = ("joint_range", "tendon_travel", "motor_velocity", "motor_acceleration")


@dataclass(frozen=True)
class WristLimits:
    beta_max_deg: float = 60.0
    tendon_travel_m: float = 0.020
    motor_velocity_rev_s: float = 20.0
    motor_accel_rev_s2: float = 1000.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta_max_deg) and 0 < self.beta_max_deg < 90):
            raise ConfigError(f"limit beta_max_deg must be in (0, 90), got {self.beta_max_deg!r}")
        if not (math.isfinite(self.tendon_travel_m) and 0 < self.tendon_travel_m <= 0.5):
            raise ConfigError(
                f"limit tendon_travel_m must be in (0, 0.5] m, got {self.tendon_travel_m!r}"
            )
        if not (
            math.isfinite(self.motor_velocity_rev_s)
            and 0 < self.motor_velocity_rev_s <= MAX_VEL_FF_REV_S
        ):
            raise ConfigError(
                f"limit motor_velocity_rev_s must be in (0, {MAX_VEL_FF_REV_S}], "
                f"got {self.motor_velocity_rev_s!r}"
            )
        if not (math.isfinite(self.motor_accel_rev_s2) and 0 < self.motor_accel_rev_s2 <= 1e5):
            raise ConfigError(
                f"limit motor_accel_rev_s2 must be in (0, 1e5], got {self.motor_accel_rev_s2!r}"
            )

    @property
    def beta_max_rad(self) -> float:
        return math.radians(self.beta_max_deg)

    def check_against(self, geometry: WristGeometry) -> None:
        """The tendon box must lie inside the joint-range disc (see the module docstring)."""
        bound = geometry.w_m * math.sin(self.beta_max_rad) / math.sqrt(2)
        if self.tendon_travel_m > bound * (1 + 1e-12):
            raise ConfigError(
                f"limit tendon_travel_m={self.tendon_travel_m} m exceeds w sin(beta_max)/sqrt(2) "
                f"= {bound:.5f} m: a command inside the tendon box could bend the wrist past "
                f"beta_max_deg={self.beta_max_deg}"
            )


def clip_tendon_box(
    target: tuple[float, float], travel: float, hits: set[str]
) -> tuple[float, float]:
    """Scale a (tendon or motor) target radially so both axes fit ``travel``: the bending
    plane alpha is kept. Adds ``tendon_travel`` to ``hits`` when it clips."""
    peak = max(abs(target[0]), abs(target[1]))
    if peak > travel:
        hits.add("tendon_travel")
        s = travel / peak
        return target[0] * s, target[1] * s
    return target[0], target[1]


class ClampCounters:
    """How many commands each limit clipped, and how many commands were clipped at all."""

    def __init__(self) -> None:
        self.by_limit = dict.fromkeys(LIMIT_NAMES, 0)
        self.commands_clipped = 0

    def record(self, hits: set[str]) -> None:
        if hits:
            self.commands_clipped += 1
            for name in hits:
                self.by_limit[name] += 1

    def as_dict(self) -> dict:
        return {"commands_clipped": self.commands_clipped, **self.by_limit}


class MotorRateLimiter:
    """Velocity/acceleration/travel limiter for one motor's position commands [rev]."""

    def __init__(
        self, lo_rev: float, hi_rev: float, velocity_rev_s: float, accel_rev_s2: float
    ) -> None:
        if not lo_rev < hi_rev:
            raise ConfigError(
                f"motor travel must be a non-empty interval, got [{lo_rev}, {hi_rev}]"
            )
        self.lo, self.hi = lo_rev, hi_rev
        self.v_max, self.a_max = velocity_rev_s, accel_rev_s2
        self.p = 0.5 * (lo_rev + hi_rev)
        self.v = 0.0

    def reset(self, position_rev: float, velocity_rev_s: float = 0.0) -> None:
        self.p = position_rev
        self.v = velocity_rev_s

    def _stop_speed(self, distance_rev: float, dt_s: float) -> float:
        # Largest v with v dt + v^2 / (2a) <= distance: after this step the motor can still
        # brake at a_max before the travel limit (the discrete stop is never longer).
        a = self.a_max
        return a * (-dt_s + math.sqrt(dt_s * dt_s + 2.0 * max(distance_rev, 0.0) / a))

    def step(self, target_rev: float, dt_s: float, hits: set[str]) -> tuple[float, float]:
        """Next command (position, velocity) toward ``target_rev``; adds clipped limits to hits."""
        accel_step = self.a_max * dt_s
        v_want = (target_rev - self.p) / dt_s
        bounds_hi = (
            (self.v + accel_step, "motor_acceleration"),
            (self.v_max, "motor_velocity"),
            (self._stop_speed(self.hi - self.p, dt_s), "tendon_travel"),
        )
        bounds_lo = (
            (self.v - accel_step, "motor_acceleration"),
            (-self.v_max, "motor_velocity"),
            (-self._stop_speed(self.p - self.lo, dt_s), "tendon_travel"),
        )
        hi, hi_name = min(bounds_hi)
        lo, lo_name = max(bounds_lo)
        v = v_want
        if v > hi:
            v = hi
            hits.add(hi_name)
        elif v < lo:
            v = lo
            hits.add(lo_name)
        p = min(max(self.p + v * dt_s, self.lo), self.hi)
        v = (p - self.p) / dt_s
        self.p, self.v = p, v
        return p, v
