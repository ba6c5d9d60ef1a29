"""Track-loss bookkeeping of the classical segmenter: per-mask flags and confidence.

A mask is judged against the recent good frames: ``empty`` (smaller than the smallest
cloth region), ``area_jump`` (its area beyond ``area_jump`` times the median of the last
good areas, either way) and ``border`` (it now touches more than ``border_touch`` of the
frame's edge while the last good mask touched at most half that). The confidence falls
linearly with the logarithm of the area ratio (0 at ``area_jump``) and with how much more
of the edge the mask touches than before (0 at ``border_touch`` more). :func:`hold_drift`
holds a colour-only mask that grows into cloth-coloured background.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from kerchief.metrics.series import median_of_few
from kerchief.segmentation.colour import ColourModel

LOST = frozenset({"empty", "area_jump", "border"})


class TrackLimits(Protocol):
    min_region_px: int
    area_jump: float
    border_touch: float


@dataclass
class GoodState:
    """What the tracker goes back to when the track is lost."""

    colour: ColourModel
    depth_ref: float | None
    mask: np.ndarray
    shape: tuple[float, float, float]  # centroid x, y and reach of the mask (pixels)
    touch: float  # fraction of the frame's edge the mask touches


def edge_touch(mask: np.ndarray) -> float:
    """Fraction of the frame's edge pixels that belong to ``mask``."""
    h, w = mask.shape
    n = (
        np.count_nonzero(mask[0])
        + np.count_nonzero(mask[-1])
        + np.count_nonzero(mask[1:-1, 0])
        + np.count_nonzero(mask[1:-1, -1])
    )
    return n / (2 * (h + w) - 4)


def check_track(
    mask: np.ndarray,
    good_areas: Sequence[int],
    good_touch: float,
    limits: TrackLimits,
    area: int | None = None,
    touch: float | None = None,
) -> tuple[list[str], float]:
    """(flags, confidence in 0..1) of ``mask`` given the recent good areas and how much of
    the frame's edge the last good mask touched (module docstring); ``area``: the mask's
    pixel count and ``touch`` its :func:`edge_touch`, if known."""
    area = int(np.count_nonzero(mask)) if area is None else area
    if area < limits.min_region_px:
        return ["empty"], 0.0
    flags: list[str] = []
    confidence = 1.0
    if len(good_areas):
        spread = abs(math.log(area / median_of_few(good_areas))) / math.log(limits.area_jump)
        confidence *= max(0.0, 1.0 - spread)
        if spread > 1.0:
            flags.append("area_jump")
    touch = edge_touch(mask) if touch is None else touch
    excess = touch - max(good_touch, limits.border_touch / 2)
    if excess > 0:
        confidence *= max(0.0, 1.0 - excess / limits.border_touch)
    if touch > limits.border_touch and good_touch <= limits.border_touch / 2:
        flags.append("border")
    return flags, confidence


def hold_drift(
    mask: np.ndarray, good_mask: np.ndarray, reference_px: float, growth: float, reach_px: int
) -> tuple[np.ndarray, bool]:
    """(mask, whether it was held): a mask grown past ``growth`` times the recent good area
    ``reference_px`` has run into cloth-coloured background; only the regions that continue
    the last good mask are kept, and if that is still too large, only what lies within
    ``reach_px`` of it."""
    if not mask.any() or np.count_nonzero(mask) <= growth * reference_px:
        return mask, False
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    touching = np.unique(labels[good_mask & mask])
    held = np.isin(labels, touching[touching > 0])
    if np.count_nonzero(held) > growth * reference_px:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach_px + 1,) * 2)
        held &= cv2.dilate(good_mask.astype(np.uint8), k).astype(bool)
    return held, True
