"""The paper's variable-axis test as a strategy: beta fixed, the bending plane turns slowly.

Hardware validation (paper, "High-low Level Control"): alpha_dot = 0.1 rad/s at
beta = 12 deg. In the strategy interface that is a constant fingertip circle of radius
D sin(b/2) + L sin(b) travelled at 0.1 rad/s. It is kept out of
:data:`kerchief.control.strategies.STRATEGIES` on purpose: that registry is the paper's
three *initiation* strategies, which the simulator compares; this one is a wrist test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from kerchief.control.strategies import STRATEGIES, Strategy, _check, make_strategy
from kerchief.types import WristGeometry

_DEFAULT = WristGeometry()


@dataclass(frozen=True)
class AxisSweep(Strategy):
    """Fingertip circle at constant bend ``beta_deg`` with the plane turning at ``alpha_rate``."""

    name: ClassVar[str] = "axis-sweep"
    beta_deg: float = 12.0
    alpha_rate_rad_s: float = 0.1
    d_m: float = _DEFAULT.d_m
    fingertip_offset_m: float = _DEFAULT.fingertip_offset_m

    def validate(self) -> None:
        _check("beta_deg", self.beta_deg, 0.0, 90.0, lo_open=True)
        _check("alpha_rate_rad_s", self.alpha_rate_rad_s, 0.0, 2 * math.pi * 50, lo_open=True)
        _check("d_m", self.d_m, 0.0, 1.0, lo_open=True)
        _check("fingertip_offset_m", self.fingertip_offset_m, 0.0, 1.0)

    def radius_m(self, t_s):
        b = math.radians(self.beta_deg)
        r = self.d_m * math.sin(b / 2) + self.fingertip_offset_m * math.sin(b)
        return np.full_like(np.asarray(t_s, dtype=float), r)

    def phase_rad(self, t_s):
        return self.alpha_rate_rad_s * np.asarray(t_s, dtype=float)

    @property
    def settle_time_s(self) -> float:
        return 0.0

    @property
    def period_s(self) -> float:
        return 2 * math.pi / self.alpha_rate_rad_s


WRIST_STRATEGIES: dict[str, type[Strategy]] = {**STRATEGIES, AxisSweep.name: AxisSweep}


def make_wrist_strategy(
    name: str, geometry: WristGeometry | None = None, **params: float
) -> Strategy:
    """Like :func:`make_strategy`, plus ``axis-sweep`` (which takes the wrist's D and L)."""
    if WRIST_STRATEGIES.get(name) is AxisSweep and geometry is not None:
        params = {"d_m": geometry.d_m, "fingertip_offset_m": geometry.fingertip_offset_m, **params}
    return make_strategy(name, WRIST_STRATEGIES, **params)
