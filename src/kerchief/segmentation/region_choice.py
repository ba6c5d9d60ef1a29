"""Which regions of a frame's cleaned mask are the cloth: the NumPy reference of the
classical tracker's region choice (:mod:`kerchief.segmentation.frame_pass`; the compiled
one is :func:`kerchief.segmentation.region_kernel.choose_paint`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Shape = tuple[float, float, float]  # centroid x, y and reach (pixels)


@dataclass(frozen=True)
class Regions:
    """8-connected regions of a cleaned mask in OpenCV's label order (label i + 1 is row
    i), in frame coordinates; ``overlap``: pixels on even rows and columns of the window
    that the previous mask also holds (None without one)."""

    areas: np.ndarray  # int64
    left: np.ndarray
    top: np.ndarray
    width: np.ndarray
    height: np.ndarray
    centroids: np.ndarray  # (n, 2) float64, x and y
    overlap: np.ndarray | None


def choose(
    regions: Regions,
    prev_shape: Shape | None,
    label_at,
    seeds: list[tuple[int, int]],
    min_region_px: int,
) -> tuple[np.ndarray, Shape | None]:
    """(keep per label, background first; the kept regions' centroid and reach or None):
    those overlapping the previous mask or lying within its reach (a spinning cloth turns
    tens of degrees per frame, so a thin fold may not overlap its last position, but it
    stays around the spin axis); without one the region holding a seed point, else the
    largest. ``label_at(y, x)`` is the label at a window pixel (None outside)."""
    areas = regions.areas
    n = areas.size + 1
    big = areas >= min_region_px
    keep = np.zeros(n, bool)
    if regions.overlap is not None and prev_shape is not None:
        overlap = regions.overlap
        cx, cy, reach = prev_shape
        dist = np.hypot(regions.centroids[:, 0] - cx, regions.centroids[:, 1] - cy)
        keep[1:] = big & ((overlap > 0) | (dist <= 1.25 * reach + 10.0))
        if overlap.max() > 0:
            keep[1 + int(np.argmax(overlap))] = True
    if not keep.any():
        for x, y in seeds:
            lab = label_at(y, x)
            if lab:
                keep[lab] = True
    if not keep.any():
        best = int(np.argmax(areas))
        if big[best]:
            keep[1 + best] = True
    if not keep.any():
        return keep, None
    # centroid and reach (farthest bounding-box corner) of what is kept, for the next
    # frame, from the region statistics instead of the pixels
    k = np.flatnonzero(keep[1:])
    w = areas[k].astype(np.float64)
    c = (regions.centroids[k] * w[:, None]).sum(axis=0) / w.sum()
    x0, y0 = regions.left[k], regions.top[k]
    x1, y1 = x0 + regions.width[k], y0 + regions.height[k]
    corners_x = np.concatenate([x0, x1]) - c[0]
    corners_y = np.concatenate([y0, y1]) - c[1]
    reach = np.sqrt(np.max(corners_x**2) + np.max(corners_y**2))
    return keep, (float(c[0]), float(c[1]), float(reach))


def kept_extent(regions: Regions, keep: np.ndarray) -> tuple[tuple[int, int, int, int] | None, int]:
    """(y0, y1, x0, x1) around the kept regions or None, and their pixel count."""
    k = np.flatnonzero(keep[1:])
    if not k.size:
        return None, 0
    y0, x0 = int(regions.top[k].min()), int(regions.left[k].min())
    y1 = int((regions.top[k] + regions.height[k]).max())
    box = y0, y1, x0, int((regions.left[k] + regions.width[k]).max())
    return box, int(regions.areas[k].sum())
