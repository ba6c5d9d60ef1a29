"""kerchief.sim: the particle-spring handkerchief of the paper, its integrators and analysis.

Public API (see docs/sim.md): :class:`SimParams`, :class:`SampledDrive`, :func:`rollout`
-> :class:`RolloutResult`, :func:`rollout_batch`, :func:`floquet_analysis`,
:func:`finite_time_jacobian_radius`, :func:`particle_unfolding`, :func:`signed_polygon_area`.
A drive is any object with ``radius_m(t)`` and ``phase_rad(t)`` (or ``contact_plane_m(t)``).
"""

from kerchief.sim.analysis import (
    FixedPointResult,
    finite_time_jacobian_radius,
    floquet_analysis,
    newton_fixed_point,
)
from kerchief.sim.batch import RolloutBatch, rollout_batch
from kerchief.sim.drive import SampledDrive, sample_drive
from kerchief.sim.params import SimParams
from kerchief.sim.rollout import RolloutResult, initial_state, rollout, steady_time_s
from kerchief.sim.unfolding import particle_unfolding, signed_polygon_area

__all__ = [
    "RolloutBatch",
    "FixedPointResult",
    "RolloutResult",
    "SampledDrive",
    "SimParams",
    "finite_time_jacobian_radius",
    "floquet_analysis",
    "initial_state",
    "newton_fixed_point",
    "rollout",
    "rollout_batch",
    "sample_drive",
    "signed_polygon_area",
    "steady_time_s",
    "particle_unfolding",
]
