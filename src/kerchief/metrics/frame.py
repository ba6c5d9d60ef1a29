"""One frame's measurement: mask + depth + intrinsics -> :class:`kerchief.types.FrameMetrics`."""

from __future__ import annotations

from typing import Literal

import numpy as np

from kerchief.errors import ConfigError
from kerchief.metrics.area import pinhole_area, unfolding_ratio
from kerchief.types import FrameMetrics, Intrinsics

AreaForm = Literal["median", "per_pixel"]


def measure_frame(
    t_ns: int,
    mask: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    reference_area_m2: float | None = None,
    form: AreaForm = "median",
) -> FrameMetrics:
    """Area (``form``: the paper's median form or the per-pixel form) and unfolding ratio.

    ``unfolding`` is NaN without a reference area; flags from :func:`pinhole_area`
    (empty mask, no/low valid depth) are carried over so a flagged frame is never
    mistaken for a frame with zero area.
    """
    if form not in ("median", "per_pixel"):
        raise ConfigError(f"area form must be 'median' or 'per_pixel', got {form!r}")
    result = pinhole_area(mask, depth, intrinsics.fx, intrinsics.fy, intrinsics.depth_scale)
    area = result.area_m2_median if form == "median" else result.area_m2_per_pixel
    if reference_area_m2 is None:
        unfolding = float("nan")
    else:
        unfolding = float(unfolding_ratio(area, reference_area_m2))
    return FrameMetrics(
        t_ns=int(t_ns),
        mask_px=result.mask_px,
        median_depth_m=result.median_depth_m,
        area_m2=area,
        unfolding=unfolding,
        valid_depth_fraction=result.valid_depth_fraction,
        flags=result.flags,
    )
