"""The paper's three initiation strategies as validated parameter objects.

Each strategy describes the fingertip (contact point) circle in the rotation plane:
radius ``R(t)`` in metres and phase ``phi(t)`` in radians (angular speed ``V(t)`` is its
derivative). The formulas are those of DESIGN.md's reference scene, so the simulator,
the controller and the synthetic twin all run the very same drive.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar

import numpy as np

from kerchief.errors import ConfigError

TWO_PI = 2.0 * math.pi

# Anything beyond these is not a handkerchief spin but a typo; refuse it by name.
MAX_RADIUS_M = 1.0
MAX_SPEED_REV_S = 50.0
MAX_TIME_S = 3600.0


def _check(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bound = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
        raise ConfigError(f"strategy parameter {name}={value!r} is outside {bound}")


@dataclass(frozen=True)
class Strategy:
    """Base class: subclasses define ``radius_m`` and ``phase_rad`` over time (vectorised)."""

    name: ClassVar[str] = "base"

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"strategy parameter {f.name} must be a number, got {value!r}")
        self.validate()

    def validate(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def radius_m(self, t_s: np.ndarray | float) -> np.ndarray:
        raise NotImplementedError

    def phase_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        raise NotImplementedError

    def speed_rad_s(self, t_s: np.ndarray | float, dt_s: float = 1e-4) -> np.ndarray:
        """Angular speed V(t) = dphi/dt (central difference of the exact phase)."""
        t = np.asarray(t_s, dtype=float)
        return (self.phase_rad(t + dt_s) - self.phase_rad(np.maximum(t - dt_s, 0.0))) / (
            t + dt_s - np.maximum(t - dt_s, 0.0)
        )

    def contact_xy_m(self, t_s: np.ndarray | float) -> np.ndarray:
        """Contact point on the rotation plane, shape (..., 2)."""
        r = self.radius_m(t_s)
        phi = self.phase_rad(t_s)
        return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)

    @property
    def settle_time_s(self) -> float:
        """Time after which the drive is strictly periodic (start of Poincaré sampling)."""
        raise NotImplementedError

    @property
    def period_s(self) -> float:
        """Fundamental period of the steady drive."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        return {"name": self.name, **asdict(self)}


@dataclass(frozen=True)
class AccelRamp(Strategy):
    """Acceleration-based ramp: R and V rise linearly over ``tk_s``, then hold."""

    name: ClassVar[str] = "accel"
    r0_m: float = 0.0125
    rt_m: float = 0.05
    v0_rev_s: float = 1.0
    vt_rev_s: float = 4.0
    tk_s: float = 2.0

    def validate(self) -> None:
        _check("r0_m", self.r0_m, 0.0, MAX_RADIUS_M)
        _check("rt_m", self.rt_m, 0.0, MAX_RADIUS_M, lo_open=True)
        _check("v0_rev_s", self.v0_rev_s, 0.0, MAX_SPEED_REV_S)
        _check("vt_rev_s", self.vt_rev_s, 0.0, MAX_SPEED_REV_S, lo_open=True)
        _check("tk_s", self.tk_s, 0.0, MAX_TIME_S, lo_open=True)

    def radius_m(self, t_s):
        tau = np.minimum(np.asarray(t_s, dtype=float), self.tk_s)
        return self.r0_m + (self.rt_m - self.r0_m) * tau / self.tk_s

    def phase_rad(self, t_s):
        t = np.asarray(t_s, dtype=float)
        tau = np.minimum(t, self.tk_s)
        v0, vt = TWO_PI * self.v0_rev_s, TWO_PI * self.vt_rev_s
        return v0 * tau + (vt - v0) * tau**2 / (2 * self.tk_s) + vt * (t - tau)

    @property
    def settle_time_s(self) -> float:
        return self.tk_s

    @property
    def period_s(self) -> float:
        return 1.0 / self.vt_rev_s


@dataclass(frozen=True)
class DirectionalThrow(Strategy):
    """Directional throw: constant speed, radius grows on an elliptic profile over ``tk_s``."""

    name: ClassVar[str] = "throw"
    r0_m: float = 0.0125
    rt_m: float = 0.05
    vt_rev_s: float = 4.0
    tk_s: float = 2.0

    def validate(self) -> None:
        _check("r0_m", self.r0_m, 0.0, MAX_RADIUS_M)
        _check("rt_m", self.rt_m, 0.0, MAX_RADIUS_M, lo_open=True)
        _check("vt_rev_s", self.vt_rev_s, 0.0, MAX_SPEED_REV_S, lo_open=True)
        _check("tk_s", self.tk_s, 0.0, MAX_TIME_S, lo_open=True)

    def radius_m(self, t_s):
        u = np.clip(np.asarray(t_s, dtype=float) / self.tk_s, 0.0, 1.0)
        return self.r0_m + (self.rt_m - self.r0_m) * np.sqrt(1.0 - (1.0 - u) ** 2)

    def phase_rad(self, t_s):
        return TWO_PI * self.vt_rev_s * np.asarray(t_s, dtype=float)

    @property
    def settle_time_s(self) -> float:
        return self.tk_s

    @property
    def period_s(self) -> float:
        return 1.0 / self.vt_rev_s


@dataclass(frozen=True)
class PeriodicInjection(Strategy):
    """Periodic energy injection: fixed radius, speed V_T (1 + a sin 2 pi f t)."""

    name: ClassVar[str] = "inject"
    r_m: float = 0.05
    vt_rev_s: float = 4.0
    modulation: float = 0.3
    freq_hz: float = 1.0

    def validate(self) -> None:
        _check("r_m", self.r_m, 0.0, MAX_RADIUS_M, lo_open=True)
        _check("vt_rev_s", self.vt_rev_s, 0.0, MAX_SPEED_REV_S, lo_open=True)
        _check("modulation", self.modulation, 0.0, 1.0)
        _check("freq_hz", self.freq_hz, 0.0, 100.0, lo_open=True)

    def radius_m(self, t_s):
        return np.full_like(np.asarray(t_s, dtype=float), self.r_m)

    def phase_rad(self, t_s):
        t = np.asarray(t_s, dtype=float)
        w = TWO_PI * self.vt_rev_s
        omega = TWO_PI * self.freq_hz
        # integral of w (1 + a sin(omega t)) dt
        return w * t + w * self.modulation * (1.0 - np.cos(omega * t)) / omega

    @property
    def settle_time_s(self) -> float:
        return 0.0

    @property
    def period_s(self) -> float:
        # The drive repeats with the modulation period (it is not periodic at 1/V_T).
        return 1.0 / self.freq_hz


STRATEGIES: dict[str, type[Strategy]] = {
    cls.name: cls for cls in (AccelRamp, DirectionalThrow, PeriodicInjection)
}


def make_strategy(
    name: str, registry: dict[str, type[Strategy]] | None = None, **params: float
) -> Strategy:
    """Build a strategy by name from ``registry`` (default :data:`STRATEGIES`); unknown names
    or parameters raise :class:`ConfigError`."""
    registry = STRATEGIES if registry is None else registry
    try:
        cls = registry[name]
    except KeyError:
        raise ConfigError(
            f"unknown strategy {name!r}; choose one of {', '.join(sorted(registry))}"
        ) from None
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ConfigError(
            f"strategy {name!r} has no parameter {unknown[0]!r}; it takes {', '.join(sorted(known))}"
        )
    return cls(**params)
