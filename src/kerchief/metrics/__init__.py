"""kerchief.metrics: pure array functions (no I/O) for areas, unfolding and series measures."""

from kerchief.metrics.area import (
    AreaResult,
    depth_to_m,
    pinhole_area,
    shoelace_area,
    unfolding_ratio,
)
from kerchief.metrics.registration import needs_registration, register_depth_to_color
from kerchief.metrics.series import (
    T90_MIN_HOLD_S,
    StayAbove,
    SteadyState,
    detect_steady_state,
    mean_and_cv,
    stay_above,
    time_to_stay_above,
)

__all__ = [
    "AreaResult",
    "StayAbove",
    "SteadyState",
    "T90_MIN_HOLD_S",
    "depth_to_m",
    "detect_steady_state",
    "mean_and_cv",
    "needs_registration",
    "pinhole_area",
    "register_depth_to_color",
    "shoelace_area",
    "stay_above",
    "time_to_stay_above",
    "unfolding_ratio",
]
