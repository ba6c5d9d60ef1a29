"""Anti-parallelogram design: the rolling radius r(psi) of the paper's eq. 3 and an optimiser.

The crossed links trace an ellipse (eq. 1) that stands in for a circular rolling surface
centred at O = (0, -h_o). ``r(psi)`` is the distance from O to the ellipse along the ray at
angle ``psi`` from the y axis (eq. 2 and 3). All lengths here are millimetres, as in the
paper. "Deviation" is max |r(psi) - r(0)|: how far the ellipse leaves the circle of radius
r(0) over the working range (the paper's figure draws it as the gap at psi = 45 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kerchief.errors import ConfigError

DEFAULT_PSI_MAX_DEG = 45.0


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive finite number of mm, got {value!r}")


def rolling_radius_mm(psi_rad, ho_mm: float, wc_mm: float, hc_mm: float) -> np.ndarray:
    """Eq. 3: r(psi). NaN where the ray misses the ellipse (h_o > h_c / 2 at large psi)."""
    if not (math.isfinite(ho_mm) and ho_mm >= 0):
        raise ConfigError(f"ho_mm must be a finite number >= 0, got {ho_mm!r}")
    _check_positive("wc_mm", wc_mm)
    _check_positive("hc_mm", hc_mm)
    psi = np.asarray(psi_rad, float)
    if np.any(np.abs(psi) >= math.pi / 2):
        raise ConfigError("psi must lie strictly between -90 and 90 degrees")
    k = hc_mm**2 / (hc_mm**2 + wc_mm**2)
    q = 1.0 + k * np.tan(psi) ** 2
    disc = ho_mm**2 + q * ((hc_mm / 2) ** 2 - ho_mm**2)
    with np.errstate(invalid="ignore"):
        root = np.where(disc >= 0, np.sqrt(np.maximum(disc, 0.0)), np.nan)
    return (ho_mm + root) / (np.cos(psi) * q)


def psi_grid_rad(psi_max_deg: float = DEFAULT_PSI_MAX_DEG, n: int = 91) -> np.ndarray:
    if not (math.isfinite(psi_max_deg) and 0 < psi_max_deg < 90):
        raise ConfigError(f"psi_max_deg must be in (0, 90), got {psi_max_deg!r}")
    if n < 2:
        raise ConfigError(f"the psi grid needs at least 2 points, got {n}")
    return np.radians(np.linspace(0.0, psi_max_deg, n))


def max_deviation_mm(r_mm: np.ndarray) -> float:
    """max |r(psi) - r(0)|; infinite if the ray misses the ellipse anywhere."""
    r = np.asarray(r_mm, float)
    if np.any(~np.isfinite(r)):
        return math.inf
    return float(np.max(np.abs(r - r[0])))


@dataclass(frozen=True)
class RollingProfile:
    psi_deg: np.ndarray
    r_mm: np.ndarray
    max_deviation_mm: float


def rolling_profile(
    ho_mm: float, wc_mm: float, hc_mm: float, psi_max_deg: float = DEFAULT_PSI_MAX_DEG, n: int = 91
) -> RollingProfile:
    psi = psi_grid_rad(psi_max_deg, n)
    r = rolling_radius_mm(psi, ho_mm, wc_mm, hc_mm)
    return RollingProfile(np.degrees(psi), r, max_deviation_mm(r))


@dataclass(frozen=True)
class DesignChoice:
    ho_mm: float
    wc_mm: float
    hc_mm: float
    rolling_radius_mm: float
    max_deviation_mm: float

    @property
    def length_to_width(self) -> float:
        return self.hc_mm / self.wc_mm


def _deviation_grid(target: float, hc: np.ndarray, ratio: np.ndarray, psi: np.ndarray):
    """Max deviation for every (h_c, ratio) pair with h_o = target - h_c / 2 (so r(0) = target)."""
    hc_g, ratio_g = np.meshgrid(hc, ratio, indexing="ij")
    ho = target - hc_g / 2
    k = ratio_g**2 / (ratio_g**2 + 1.0)  # h_c^2 / (h_c^2 + w_c^2) with w_c = h_c / ratio
    q = 1.0 + k[..., None] * np.tan(psi) ** 2
    disc = ho[..., None] ** 2 + q * ((hc_g[..., None] / 2) ** 2 - ho[..., None] ** 2)
    with np.errstate(invalid="ignore"):
        r = (ho[..., None] + np.sqrt(disc)) / (np.cos(psi) * q)
    dev = np.max(np.abs(r - target), axis=-1)
    return np.where(np.isfinite(dev) & (disc.min(axis=-1) >= 0), dev, np.inf)


def optimise_design(
    target_radius_mm: float,
    max_length_to_width: float,
    psi_max_deg: float = DEFAULT_PSI_MAX_DEG,
    min_ho_mm: float = 0.0,
    min_length_to_width: float = 0.2,
) -> DesignChoice:
    """Pick (h_o, w_c, h_c) with r(0) = target and h_c / w_c <= max, minimising the deviation.

    r(0) = h_o + h_c / 2 fixes h_o from h_c; the deviation then depends on h_c and the ratio
    h_c / w_c only. A coarse grid over both, then two zoomed grids around the best cell
    (the objective is smooth and unimodal along each axis over the feasible set).
    """
    _check_positive("target_radius_mm", target_radius_mm)
    _check_positive("max_length_to_width", max_length_to_width)
    if not (0 < min_length_to_width <= max_length_to_width):
        raise ConfigError(
            f"min_length_to_width must be in (0, max_length_to_width], got {min_length_to_width}"
        )
    if not (math.isfinite(min_ho_mm) and 0 <= min_ho_mm < target_radius_mm):
        raise ConfigError(f"min_ho_mm must be in [0, target_radius_mm), got {min_ho_mm!r}")
    psi = psi_grid_rad(psi_max_deg, 46)
    hc_lo, hc_hi = 1e-3 * target_radius_mm, 2 * (target_radius_mm - min_ho_mm)
    ra_lo, ra_hi = min_length_to_width, max_length_to_width
    best = None
    for _ in range(4):
        hc = np.linspace(hc_lo, hc_hi, 161)
        ratio = np.linspace(ra_lo, ra_hi, 81)
        dev = _deviation_grid(target_radius_mm, hc, ratio, psi)
        i, j = np.unravel_index(np.argmin(dev), dev.shape)
        best = (float(hc[i]), float(ratio[j]), float(dev[i, j]))
        dh, dr = 2 * (hc[1] - hc[0]), 2 * (ratio[1] - ratio[0])
        hc_lo, hc_hi = max(hc_lo, best[0] - dh), min(hc_hi, best[0] + dh)
        ra_lo, ra_hi = max(ra_lo, best[1] - dr), min(ra_hi, best[1] + dr)
    hc_best, ratio_best, _ = best
    if not math.isfinite(best[2]):
        raise ConfigError("no feasible design: relax max_length_to_width or min_ho_mm")
    ho = target_radius_mm - hc_best / 2
    wc = hc_best / ratio_best
    profile = rolling_profile(ho, wc, hc_best, psi_max_deg)
    return DesignChoice(ho, wc, hc_best, target_radius_mm, profile.max_deviation_mm)
