"""Unfolding: shoelace area of the particles projected on the rotation plane / unfolded area."""

from __future__ import annotations

import numpy as np


def signed_polygon_area(xy: np.ndarray) -> np.ndarray:
    """Signed area of polygons ``xy`` (..., n, 2), vertices in order (counter-clockwise > 0)."""
    pts = np.asarray(xy, dtype=float)
    x, y = pts[..., 0], pts[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def particle_unfolding(
    positions_m: np.ndarray, basis: np.ndarray, unfolded_area_m2: float
) -> np.ndarray:
    """|shoelace area| of (..., 8, 3) world positions projected on the plane (rows e1, e2 of
    ``basis``) over the fully unfolded area. A flipped cloth counts like an upright one."""
    plane_xy = np.asarray(positions_m, dtype=float) @ np.asarray(basis)[:2].T
    return np.abs(signed_polygon_area(plane_xy)) / unfolded_area_m2
