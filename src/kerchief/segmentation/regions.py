"""Mask and edge helpers of the classical initialisation: picking the cloth's region,
filling holes, edge strength, the edge-stopped flood, how well an outline follows an
edge, and skin-coloured pixels."""

from __future__ import annotations

import cv2
import numpy as np


def pick_component(
    mask: np.ndarray,
    points: list[tuple[int, int]],
    min_px: int,
    like: np.ndarray | None = None,
    centred: bool = False,
) -> np.ndarray:
    """The connected region(s) of ``mask`` holding ``points`` (the nearest region for a point
    in a gap), else the one overlapping ``like`` most, else the largest; empty if smaller
    than ``min_px``."""
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=8
    )
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.zeros(n, bool)
    if points:
        ys, xs = np.nonzero(labels)
        for x, y in points:
            x = min(max(int(x), 0), mask.shape[1] - 1)
            y = min(max(int(y), 0), mask.shape[0] - 1)
            hit = labels[y, x]
            if hit == 0 and xs.size:  # a point in a gap of the mask: the nearest region
                j = int(np.argmin((xs - x) ** 2 + (ys - y) ** 2))
                hit = labels[ys[j], xs[j]]
            keep[hit] = True
    elif like is not None and like.any():
        overlap = np.bincount(labels[like], minlength=n)[1:]
        if overlap.max() > 0:
            keep[1 + int(np.argmax(overlap))] = True
    if not keep.any():
        keep[1 + int(np.argmax(_salience(stats, centroids, mask.shape) if centred else areas))] = (
            True
        )
    keep[0] = False
    keep[1:] &= areas >= min_px
    return keep[labels]


def _salience(stats: np.ndarray, centroids: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Area weighted towards the middle of the picture and away from its border: a centred
    object is the cloth, not a second one the frame cuts."""
    h, w = shape
    x0, y0 = stats[1:, cv2.CC_STAT_LEFT], stats[1:, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[1:, cv2.CC_STAT_WIDTH], y0 + stats[1:, cv2.CC_STAT_HEIGHT]
    cut = (x0 <= 0) | (y0 <= 0) | (x1 >= w) | (y1 >= h)
    d = np.hypot((centroids[1:, 0] - w / 2) / w, (centroids[1:, 1] - h / 2) / h) / np.hypot(
        0.5, 0.5
    )
    return stats[1:, cv2.CC_STAT_AREA] * (1.0 - 0.5 * d) * np.where(cut, 0.4, 1.0)


def fill_holes(mask: np.ndarray, max_frac: float) -> np.ndarray:
    """Fill enclosed background regions smaller than ``max_frac`` of the mask's area."""
    area = int(np.count_nonzero(mask))
    if area == 0 or max_frac <= 0:
        return mask
    h, w = mask.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    out = mask.copy()
    for i in range(1, n):
        x, y, bw, bh, a = stats[i]
        if x > 0 and y > 0 and x + bw < w and y + bh < h and a < max_frac * area:
            out[labels == i] = True
    return out


def edge_strength(lab: np.ndarray) -> np.ndarray:
    """Gradient magnitude of a (smoothed) CIELAB image, summed over its channels (float32)."""
    f = lab.astype(np.float32)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    g = np.sqrt(gx * gx + gy * gy)
    return g.sum(axis=2) / 8.0  # Sobel's 3x3 weights sum to 8: levels per pixel


def flood_background(
    lab: np.ndarray, seeds: np.ndarray, step: float, barrier: np.ndarray | None = None
) -> np.ndarray:
    """Pixels reached from ``seeds`` through neighbours differing by at most ``step`` in
    each channel of ``lab`` (4-connected), seeds included; ``barrier`` pixels (edges) are
    never entered, so a soft gradient inside the cloth cannot carry the flood across it."""
    h, w = seeds.shape
    mask = np.zeros((h + 2, w + 2), np.uint8)
    if barrier is not None:
        mask[1:-1, 1:-1][barrier & ~seeds] = 2
    mask[1:-1, 1:-1][seeds] = 1
    inner = seeds & ~cv2.erode(seeds.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    ys, xs = np.nonzero(inner)
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8)
    diff = (float(step),) * 3
    for y, x in zip(ys.tolist(), xs.tolist(), strict=True):
        for yy, xx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= yy < h and 0 <= xx < w and not mask[yy + 1, xx + 1]:
                cv2.floodFill(lab, mask, (xx, yy), 0, diff, diff, flags)
    return mask[1:-1, 1:-1] == 1


def boundary_contrast(mask: np.ndarray, edges: np.ndarray) -> float:
    """Mean edge strength on ``mask``'s outline: how well it follows a visible edge."""
    m8 = mask.astype(np.uint8)
    ring = (cv2.dilate(m8, np.ones((3, 3), np.uint8)) > 0) & ~(
        cv2.erode(m8, np.ones((3, 3), np.uint8)) > 0
    )
    return float(edges[ring].mean()) if ring.any() else 0.0


def skin_pixels(rgb: np.ndarray) -> np.ndarray:
    """Skin-coloured pixels (bool) of an RGB image: Chai and Ngan's chrominance range
    (Cr 133-173, Cb 77-127) and Kovac, Peer and Solina's RGB rule, specks opened away."""
    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    cr, cb = ycc[..., 1], ycc[..., 2]
    skin = (cr >= 133) & (cr <= 173) & (cb >= 77) & (cb <= 127)
    # and Kovac et al.'s RGB rule: chrominance alone takes gold and beige for skin
    r, g, b = (rgb[..., i].astype(np.int16) for i in range(3))
    spread = rgb.max(axis=2).astype(np.int16) - rgb.min(axis=2)
    skin &= (r > 95) & (g > 40) & (b > 20) & (spread > 15) & (r - g > 15) & (r > b)
    skin = skin.astype(np.uint8)
    return cv2.morphologyEx(skin, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
