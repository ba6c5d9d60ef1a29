"""From a strategy's fingertip circle (R(t), phi(t)) to joint commands (alpha(t), beta(t)).

alpha follows the contact phase (the fingertip lies in the bending plane, at angle alpha
about the spin axis) and beta comes from R(t) by inverting the fingertip radius
D sin(b/2) + L sin(b). Radii beyond the joint range are clipped to beta_max and flagged.
"""

from __future__ import annotations

import math

import numpy as np

from kerchief.control.kinematics import (
    beta_for_fingertip_radius,
    fingertip_radius_m,
    wrap_angle_rad,
)
from kerchief.control.strategies import Strategy
from kerchief.types import WristGeometry


def joint_commands(
    strategy: Strategy,
    t_s,
    geometry: WristGeometry | None = None,
    beta_max_rad: float = math.pi / 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(alpha_rad, beta_rad, clipped) at strategy times ``t_s`` (vectorised)."""
    g = geometry or WristGeometry()
    r = np.asarray(strategy.radius_m(t_s), dtype=float)
    r_max = float(fingertip_radius_m(beta_max_rad, g))
    clipped = r > r_max
    beta = beta_for_fingertip_radius(np.minimum(r, r_max), g, beta_max_rad)
    alpha = wrap_angle_rad(strategy.phase_rad(t_s))
    return alpha, beta, clipped
