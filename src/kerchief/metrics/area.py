"""Cloth area from a segmentation mask and a depth image (pinhole model).

Two forms are computed side by side:

* the paper's *median form* ``A = N_px * (Z/fx) * (Z/fy)`` with ``Z`` the median valid
  depth inside the mask: robust to depth noise, but it assumes the cloth is a
  fronto-parallel plane, so it drifts when the cloth is tilted or curved;
* the *per-pixel form* ``sum_i Z_i**2 / (fx * fy)`` over mask pixels with valid depth:
  each pixel contributes the patch it sees at its own depth. Pixels without depth
  (holes: NaN, zero, or negative) would otherwise shrink the cloth, so the sum is
  scaled by ``N_px / N_valid`` (mean of ``Z_i**2`` over valid pixels times ``N_px``);
  with full depth coverage it equals the plain sum.

Invalid depth is excluded from both and counted in ``valid_depth_fraction``. An empty
mask, or one without any valid depth, gives NaN areas with a flag, never a division by zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kerchief.errors import DataError

FLAG_EMPTY_MASK = "empty_mask"
FLAG_NO_VALID_DEPTH = "no_valid_depth"
FLAG_LOW_VALID_DEPTH = "low_valid_depth"

# Below this fraction of mask pixels with depth the median is still defined, but the
# number deserves a second look (a reflective or out-of-range cloth).
LOW_VALID_DEPTH_FRACTION = 0.5


@dataclass(frozen=True)
class AreaResult:
    """Area of one mask; areas in m^2, depth in m. NaN where undefined (see ``flags``)."""

    mask_px: int
    valid_px: int
    median_depth_m: float
    area_m2_median: float
    area_m2_per_pixel: float
    valid_depth_fraction: float
    flags: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, object]:
        return {
            "mask_px": self.mask_px,
            "median_depth_m": self.median_depth_m,
            "area_m2_median": self.area_m2_median,
            "area_m2_per_pixel": self.area_m2_per_pixel,
            "valid_depth_fraction": self.valid_depth_fraction,
            "flags": list(self.flags),
        }


def depth_to_m(depth: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """Depth image in metres (float32) with every invalid pixel set to NaN.

    Integer depth (e.g. uint16 RealSense units) is multiplied by ``depth_scale``;
    float depth is taken as metres already. Zero, negative, NaN and inf mean "no depth".
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise DataError(f"depth must be a 2-D image, got shape {depth.shape}")
    if np.issubdtype(depth.dtype, np.integer) or depth.dtype == np.bool_:
        if not (math.isfinite(depth_scale) and depth_scale > 0):
            raise DataError(f"depth_scale must be positive, got {depth_scale}")
        out = depth.astype(np.float32) * np.float32(depth_scale)
    elif np.issubdtype(depth.dtype, np.floating):
        out = depth.astype(np.float32, copy=True)
    else:
        raise DataError(f"depth must be integer or float, got dtype {depth.dtype}")
    out[~np.isfinite(out) | (out <= 0)] = np.nan
    return out


def _check_mask(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise DataError(f"mask must be a 2-D image, got shape {mask.shape}")
    if mask.shape != shape:
        raise DataError(f"mask shape {mask.shape} does not match depth shape {shape}")
    return mask.astype(bool, copy=False)


def pinhole_area(
    mask: np.ndarray,
    depth: np.ndarray,
    fx: float,
    fy: float,
    depth_scale: float = 0.001,
) -> AreaResult:
    """Area of the surface under ``mask`` seen at ``depth`` by a pinhole camera (fx, fy px).

    ``depth`` is aligned with the mask (same shape): uint16 units times ``depth_scale``
    or float metres.
    """
    for name, f in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(f) and f > 0):
            raise DataError(f"{name} must be a positive finite number of pixels, got {f}")
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise DataError(f"depth must be a 2-D image, got shape {depth.shape}")
    mask = _check_mask(mask, depth.shape)
    mask_px = int(np.count_nonzero(mask))
    nan = float("nan")
    if mask_px == 0:
        return AreaResult(0, 0, nan, nan, nan, nan, (FLAG_EMPTY_MASK,))
    # convert only the pixels under the mask (the same rules as depth_to_m, a third the work)
    z = depth_to_m(depth[mask][None, :], depth_scale)[0]
    z = z[np.isfinite(z)]
    valid_px = int(z.size)
    fraction = valid_px / mask_px
    if valid_px == 0:
        return AreaResult(mask_px, 0, nan, nan, nan, 0.0, (FLAG_NO_VALID_DEPTH,))
    z64 = z.astype(np.float64)
    median_m = float(np.median(z64))
    area_median = mask_px * (median_m / fx) * (median_m / fy)
    area_per_pixel = mask_px * float(np.mean(z64 * z64)) / (fx * fy)
    flags = (FLAG_LOW_VALID_DEPTH,) if fraction < LOW_VALID_DEPTH_FRACTION else ()
    return AreaResult(mask_px, valid_px, median_m, area_median, area_per_pixel, fraction, flags)


def unfolding_ratio(area_m2: float | np.ndarray, reference_area_m2: float) -> float | np.ndarray:
    """Area over the fully unfolded reference area (the session manifest's)."""
    if not (math.isfinite(reference_area_m2) and reference_area_m2 > 0):
        raise DataError(f"reference area must be positive, got {reference_area_m2} m^2")
    if np.ndim(area_m2) == 0:
        return float(area_m2) / reference_area_m2
    return np.asarray(area_m2, dtype=np.float64) / reference_area_m2


def shoelace_area(xy: np.ndarray) -> float | np.ndarray:
    """Unsigned area of polygon(s) with vertices ``xy[..., N, 2]`` in order (any winding)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim < 2 or xy.shape[-1] != 2 or xy.shape[-2] < 3:
        raise DataError(f"polygon vertices must have shape (..., N>=3, 2), got {xy.shape}")
    x, y = xy[..., 0], xy[..., 1]
    twice = np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)
    area = 0.5 * np.abs(twice)
    return float(area) if np.ndim(area) == 0 else area
