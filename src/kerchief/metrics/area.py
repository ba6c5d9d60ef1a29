"""Cloth area from a segmentation mask and a depth image (pinhole model).

Two forms are computed side by side:

* the paper's *median form* ``A = N_px * (Z/fx) * (Z/fy)`` with ``Z`` the median valid
  depth inside the mask: robust to depth noise, but it assumes the cloth is a
  fronto-parallel plane, so it drifts when the cloth is tilted or curved;
* the *per-pixel form*: each pixel contributes the patch it covers on the plane square
  to the camera axis (the paper's projected area), ``Z_i (Z_i + r_i . grad Z) / (fx fy)``
  with ``r_i`` the pixel's offset from the principal point and ``grad Z`` the cloth's
  depth gradient (of its smoothed inverse depth, see :func:`_projected_z2`). ``Z_i**2 / (fx fy)`` alone is
  the patch at the pixel's own depth: on a cloth whose rim sits above or below its middle
  (a cone, as a spinning cloth hangs) perspective makes that ~1 % too large or small; the
  gradient term (from the Jacobian of the back-projection (u, v) -> (X, Y)) removes it
  (docs/area-accuracy.md). Pixels without depth (holes: NaN, zero, or
  negative) would otherwise shrink the cloth, so the sum is scaled by ``N_px / N_valid``
  (the mean over valid pixels times ``N_px``); a flying pixel (depth off the cloth's
  surface, mixed with the background's) takes the cloth's depth around it in this form.

Invalid depth is excluded from both and counted in ``valid_depth_fraction``. An empty
mask, or one without any valid depth, gives NaN areas with a flag, never a division by zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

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


# fewer valid depth pixels than this: no depth-gradient fit, the plain Z^2 patch
MIN_FIT_PX = 50
GRADIENT_SIGMA_PX = 2.0  # smoothing of the inverse depth before its gradient
FLYING_REL = 0.015  # depth this far (relative) from the cloth's surface fit is not the cloth's


def _projected_z2(
    z: np.ndarray, rows: np.ndarray, cols: np.ndarray, cx: float, cy: float
) -> np.ndarray:
    """Per valid pixel ``Z (Z + du dZ/du + dv dZ/dv)`` in m^2 times fx fy: the pixel's patch
    on the plane square to the axis, (du, dv) its offset from the principal point.

    Depth far from a quadratic fit of the inverse depth 1/Z (beyond 3 robust sigmas, at
    least ``FLYING_REL`` of the depth) is not the cloth's: a flying pixel on the silhouette
    mixes in the background behind, and its Z^2 would count it several times over; it takes
    the smoothed depth of the cloth around it instead. The gradient is taken on 1/Z (linear in the pixel on any plane),
    smoothed by a normalised Gaussian (``GRADIENT_SIGMA_PX``) and differentiated: a pixel's
    own depth noise does not enter its gradient, so noise averages out of the sum.
    ``dZ = -Z^2 d(1/Z)``."""
    import cv2

    if z.size < MIN_FIT_PX:
        return z * z
    inv = 1.0 / z
    du, dv = cols - cx, rows - cy
    fit = _quadratic_fit(inv, du, dv)
    res = inv - fit
    sigma = max(1.4826 * float(np.median(np.abs(res))), FLYING_REL / 3 * float(np.median(inv)))
    keep = np.abs(res) <= 3.0 * sigma
    if keep.sum() < MIN_FIT_PX:
        return z * z
    r0, c0 = int(rows.min()) - 3, int(cols.min()) - 3
    rr, cc = (rows - r0).astype(np.intp), (cols - c0).astype(np.intp)
    shape = (int(rr.max()) + 4, int(cc.max()) + 4)
    at = rr * shape[1] + cc  # flat indices into the grid: 1-D gathers, not 2-D ones
    # value and weight as the two channels of one image: one blur call for both
    grid = np.zeros((*shape, 2), np.float64)
    flat = grid.reshape(-1, 2)
    kept = at[keep]
    flat[kept, 0] = inv[keep]
    flat[kept, 1] = 1.0
    k = int(2 * round(3 * GRADIENT_SIGMA_PX) + 1)
    blurred = cv2.GaussianBlur(grid, (k, k), GRADIENT_SIGMA_PX)
    sv, sw = blurred[..., 0], blurred[..., 1]
    smooth = np.where(sw > 1e-6, sv / np.maximum(sw, 1e-6), 0.0).ravel()
    # central differences at the points (np.gradient's interior; every point is 3 px from
    # the grid's edge)
    gu = (smooth.take(at + 1) - smooth.take(at - 1)) / 2.0
    gv = (smooth.take(at + shape[1]) - smooth.take(at - shape[1])) / 2.0
    # a neighbour without support (outside the cloth) gives no gradient: no correction there
    support = (sw > 0.05).view(np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    ok = cv2.erode(support, cross).ravel().take(at) > 0
    radial_w = np.where(ok, du * gu + dv * gv, 0.0)
    # a flying pixel takes the cloth's depth around it (dropping it would drop depth-
    # selectively: the fit's misfit is not random in depth)
    local = np.where(support.ravel().take(at) > 0, smooth.take(at), fit)
    z = np.where(keep, z, 1.0 / np.maximum(local, 1e-6))
    return z * z * (1.0 - z * radial_w)


def _quadratic_fit(y: np.ndarray, du: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """Least-squares fit of ``y`` by 1, u, v, u^2, uv, v^2, evaluated at the points: the
    normal equations in coordinates scaled to about [-1, 1] (well conditioned), a 6x6
    solve instead of an SVD of the N x 6 design."""
    s = max(float(np.max(np.abs(du))), float(np.max(np.abs(dv))), 1.0)
    u, v = du / s, dv / s
    design = np.empty((6, u.size))  # one monomial a row: contiguous writes
    design[0] = 1.0
    design[1], design[2] = u, v
    np.multiply(u, u, out=design[3])
    np.multiply(u, v, out=design[4])
    np.multiply(v, v, out=design[5])
    coef = np.linalg.lstsq(design @ design.T, design @ y, rcond=None)[0]
    return coef @ design


def _covered_patches(
    coverage: np.ndarray, rows: np.ndarray, cols: np.ndarray, patch: np.ndarray
) -> float:
    """sum(coverage x patch): each pixel's covered fraction times its patch; a pixel with no
    patch of its own (outside the mask, or a hole) takes the patch the cloth has around it
    (a normalised Gaussian of the mask's patches), else the mask's mean patch. A rim the
    binary mask missed lies where the cloth is farthest or nearest: the mask's mean would
    not do for it."""
    import cv2

    on = coverage > 0
    rr, cc = np.flatnonzero(on.any(axis=1)), np.flatnonzero(on.any(axis=0))  # its box
    r0, c0 = max(int(min(rr[0], rows.min())) - 8, 0), max(int(min(cc[0], cols.min())) - 8, 0)
    r1 = min(int(max(rr[-1], rows.max())) + 9, coverage.shape[0])
    c1 = min(int(max(cc[-1], cols.max())) + 9, coverage.shape[1])
    # only the box around the cloth is read: outside it coverage is 0
    cov = np.clip(np.asarray(coverage[r0:r1, c0:c1], dtype=np.float64), 0.0, 1.0)
    grid = np.zeros((r1 - r0, c1 - c0, 2))  # patch and "has a patch": one blur for both
    at = (rows - r0) * (c1 - c0) + (cols - c0)
    flat = grid.reshape(-1, 2)
    flat[at, 0] = patch
    flat[at, 1] = 1.0
    k = int(2 * round(3 * GRADIENT_SIGMA_PX) + 1)
    blurred = cv2.GaussianBlur(grid, (k, k), GRADIENT_SIGMA_PX)
    sv, sw = blurred[..., 0], blurred[..., 1]
    val, has = grid[..., 0], grid[..., 1]
    around = np.where(sw > 1e-3, sv / np.maximum(sw, 1e-3), float(np.mean(patch)))
    own = np.where(has > 0, val, around)
    return float(np.sum(cov * own))


def pinhole_area(
    mask: np.ndarray,
    depth: np.ndarray,
    fx: float,
    fy: float,
    depth_scale: float = 0.001,
    *,
    cx: float | None = None,
    cy: float | None = None,
    coverage: np.ndarray | None = None,
    backend: Literal["numba", "numpy"] = "numba",
    mask_box: tuple[int, int, int, int] | None = None,
    coverage_box: tuple[int, int, int, int] | None = None,
) -> AreaResult:
    """Area of the surface under ``mask`` seen at ``depth`` by a pinhole camera (fx, fy px;
    principal point cx, cy px, default the image centre).

    ``coverage`` (H, W) in [0, 1]: how much of each pixel the cloth covers (soft mask
    edges, :func:`kerchief.segmentation.soft_edge.edge_coverage`); the per-pixel form then
    sums each pixel's covered fraction times its patch (pixels without depth of their own:
    the cloth's patch around them), instead of ``N_px`` mask pixels of the mean patch (the
    median form stays the paper's, on the binary mask).

    ``depth`` is aligned with the mask (same shape): uint16 units times ``depth_scale``
    or float metres. ``backend``: the compiled path (:mod:`kerchief.metrics.area_kernel`,
    the default) or the NumPy reference it is tested against.

    ``mask_box`` (r0, r1, c0, c1, half-open): the mask's bounding box
    (:func:`kerchief.metrics.kernel_common.bbox`), ``coverage_box``: a box outside which
    ``coverage`` is 0 (:func:`kerchief.segmentation.soft_edge.edge_coverage_boxed` gives
    both): a caller that has them spares the compiled path its scans for them (the
    reference finds its own).
    """
    if backend not in ("numba", "numpy"):
        raise DataError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    for name, f in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(f) and f > 0):
            raise DataError(f"{name} must be a positive finite number of pixels, got {f}")
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise DataError(f"depth must be a 2-D image, got shape {depth.shape}")
    mask = _check_mask(mask, depth.shape)
    if coverage is not None:
        coverage = np.asarray(coverage)
        if coverage.shape != mask.shape:
            raise DataError(f"coverage shape {coverage.shape} does not match mask {mask.shape}")
    h, w = mask.shape
    cx = (w - 1) / 2.0 if cx is None else cx
    cy = (h - 1) / 2.0 if cy is None else cy
    if backend == "numba":
        boxes = (mask_box, None if coverage is None else coverage_box)
        return _pinhole_area_numba(mask, depth, fx, fy, depth_scale, cx, cy, coverage, boxes)
    mask_px = int(np.count_nonzero(mask))
    nan = float("nan")
    if mask_px == 0:
        return AreaResult(0, 0, nan, nan, nan, nan, (FLAG_EMPTY_MASK,))
    # convert only the pixels under the mask (the same rules as depth_to_m, a third the work)
    z = depth_to_m(depth[mask][None, :], depth_scale)[0]
    ok = np.isfinite(z)
    z = z[ok]
    valid_px = int(z.size)
    fraction = valid_px / mask_px
    if valid_px == 0:
        return AreaResult(mask_px, 0, nan, nan, nan, 0.0, (FLAG_NO_VALID_DEPTH,))
    z64 = z.astype(np.float64)
    median_m = float(np.median(z64))
    area_median = mask_px * (median_m / fx) * (median_m / fy)
    rows, cols = np.nonzero(mask)
    patch = _projected_z2(z64, rows[ok].astype(float), cols[ok].astype(float), cx, cy)
    if coverage is None:
        area_per_pixel = mask_px * float(np.mean(patch)) / (fx * fy)
    else:
        weighted = _covered_patches(coverage, rows[ok], cols[ok], patch)
        area_per_pixel = weighted / (fx * fy)
    flags = (FLAG_LOW_VALID_DEPTH,) if fraction < LOW_VALID_DEPTH_FRACTION else ()
    return AreaResult(mask_px, valid_px, median_m, area_median, area_per_pixel, fraction, flags)


def _pinhole_area_numba(mask, depth, fx, fy, depth_scale, cx, cy, coverage, boxes) -> AreaResult:
    """pinhole_area's figures by the compiled path (the same flags and NaNs)."""
    from kerchief.metrics.area_kernel import per_pixel

    if np.issubdtype(depth.dtype, np.integer) or depth.dtype == np.bool_:
        if not (math.isfinite(depth_scale) and depth_scale > 0):
            raise DataError(f"depth_scale must be positive, got {depth_scale}")
    elif not np.issubdtype(depth.dtype, np.floating):
        raise DataError(f"depth must be integer or float, got dtype {depth.dtype}")
    mask_px, valid_px, median_m, mean_patch, weighted = per_pixel(
        mask, depth, depth_scale, cx, cy, coverage,
        min_fit=MIN_FIT_PX, flying_rel=FLYING_REL, sigma_px=GRADIENT_SIGMA_PX,
        mask_box=boxes[0], coverage_box=boxes[1],
    )  # fmt: skip
    nan = float("nan")
    if mask_px == 0:
        return AreaResult(0, 0, nan, nan, nan, nan, (FLAG_EMPTY_MASK,))
    if valid_px == 0:
        return AreaResult(mask_px, 0, nan, nan, nan, 0.0, (FLAG_NO_VALID_DEPTH,))
    fraction = valid_px / mask_px
    area_median = mask_px * (median_m / fx) * (median_m / fy)
    area_per_pixel = (mask_px * mean_patch if weighted is None else weighted) / (fx * fy)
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
