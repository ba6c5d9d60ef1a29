"""The classical segmenter's depth band, and the cloth's leading edge that depth lags behind.

The band keeps cloth-coloured pixels whose depth lies within ``band`` of the cloth's last
median depth (or that have no depth): things in front of or behind the cloth are not it.
But a depth camera without hardware sync exposes depth and colour at different times (the
twin: depth 2 ms first), and a spinning cloth moves in between: along its leading edge
the colour shows cloth where the depth still shows the background behind. That strip is
a distance the cloth travels (its tips: 2 pi x 4 rev/s x 2 ms = 5 % of their radius), so
in pixels it grows with the resolution: 1-2 px at 320x240, 5-8 px at 848x480, beyond the
soft edge's reach (soft_edge.BAND_PX), and rejecting it made the area read low by ~1 % at
848x480 and 1280x720 (docs/area-accuracy.md). A pixel whose depth is *behind* the band is
therefore kept where it lies within ``lead_fraction`` of the cloth's reach (its radius in
pixels, so the same share of the cloth at every resolution) of a pixel the band confirms;
a pixel in front of the band is never the cloth. :func:`band_limits` is the same band as
bounds of the depth's own type, for the compiled pass (track_kernel.candidate_words).
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np


def depth_band(
    depth: np.ndarray | None, ref: float | None, band_m: float, depth_scale: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """(inside the band or without depth, behind the band) per pixel; None when there is
    no depth or no reference (``ref`` in the depth's units: integer units or metres)."""
    if depth is None or ref is None:
        return None
    if np.issubdtype(depth.dtype, np.integer):
        band = band_m / depth_scale
        inside = cv2.inRange(depth, max(1.0, ref - band), ref + band) > 0
        return inside | (depth == 0), depth > ref + band
    d = depth.astype(np.float32, copy=False)
    inside = cv2.inRange(d, ref - band_m, ref + band_m) > 0
    return inside | ~(d > 0), d > ref + band_m  # NaN and non-positive depth: "no depth"


def gate(
    cloth: np.ndarray,
    band: tuple[np.ndarray, np.ndarray] | None,
    reach_px: float | None,
    lead_fraction: float,
) -> np.ndarray:
    """The cloth-coloured pixels the depth allows: inside the band, and behind it within
    ``lead_fraction * reach_px`` of one inside (the leading edge; see the module)."""
    if band is None:
        return cloth
    inside, behind = band
    sure = cloth & inside
    lead_px = 0.0 if reach_px is None else lead_fraction * reach_px
    if lead_px < 1.0 or not sure.any():
        return sure
    lagging = cloth & behind
    if not lagging.any():
        return sure
    away = cv2.distanceTransform((~sure).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return sure | (lagging & (away <= math.ceil(lead_px)))


@functools.cache
def _integer_top(dtype: np.dtype) -> int:
    return int(np.iinfo(dtype).max)


def band_limits(dtype: np.dtype, ref: float, band_m: float, depth_scale: float):
    """(lo, hi, behind, float depth) such that lo <= d <= hi is what ``cv2.inRange`` keeps
    and d > behind what the reference's comparison calls behind, as values of the depth's
    own type (the compiled test then runs in its narrow lanes): integers for integer depth
    (inRange rounds its bounds half to even; d > x is d > floor(x); bounds past the type's
    largest value clipped to it, which keeps the same depths), float32 for float depth."""
    if dtype.kind in "iu":
        band = band_m / depth_scale
        top, kind = _integer_top(dtype), dtype.type
        lo = min(round(max(1.0, ref - band)), top)  # ref <= top: lo > top cannot happen
        hi, behind = min(round(ref + band), top), min(math.floor(ref + band), top)
        return kind(lo), kind(hi), kind(behind), False
    f32 = np.float32  # float32 depth: the bounds and the comparison in float32
    return f32(ref - band_m), f32(ref + band_m), f32(ref + band_m), True
