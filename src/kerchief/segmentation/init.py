"""First-frame (and re-) initialisation of the classical segmenter: where is the cloth?

Two ways, neither hinging on one colour threshold:

- depth (when the frame has enough valid depth): the cloth is the large near surface in
  front of the camera. Valid depths are split in two by Otsu's threshold; when the near
  class lies clearly in front of the far one (by more than the depth band), its largest
  connected region (or the one holding a prompt point) is the cloth.
- colour (no depth, or depth that does not separate): the background is what touches the
  frame border (or lies outside a prompt box) and everything that continues it smoothly:
  a flood fill from there in CIELAB, stepping between neighbouring pixels that differ by at
  most a few levels, follows light gradients and soft shadows but stops at the cloth's
  edge. GrabCut, seeded with the flooded pixels as probable background, the rest as
  probable cloth, what lies deep inside the unflooded part (``core_frac``) as certain cloth
  (a flood that leaves less such core than ``min_core_frac`` of the frame or box is taken
  to have leaked through a weak spot of the cloth's edge, and is redone with half, then a
  quarter of the step), the border or outside of the box as certain background and
  prompt points
  as certain cloth/background, then settles each pixel with colour models (two 5-component
  Gaussian mixtures) and a smoothness term. It runs on the frame scaled to
  ``init_side_px`` (GrabCut costs ~40 ms per 256 px frame and iteration here, seconds at
  640 px); the pixels near the up-scaled boundary are then decided again at full
  resolution by the same two mixtures.

A box prompt (or, on re-initialisation, a box around the last good mask) crops the frame
to the box plus a margin: the background models then learn only what surrounds the cloth,
not other surfaces elsewhere in the picture (a floor beside the table the cloth lies on).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from kerchief.segmentation.base import Prompt
from kerchief.segmentation.colour import mixture_log_density
from kerchief.types import Frame

_K = 5  # Gaussian components per class in OpenCV's GrabCut model (65 doubles)


@dataclass(frozen=True)
class InitParams:
    side_px: int = 256  # GrabCut runs on the frame (or box crop) scaled to this longest side
    iterations: int = 5  # GrabCut iterations
    flood_step: float = 5.0  # CIELAB levels allowed between neighbouring background pixels
    border_frac: float = 0.0  # certain-background ring, fraction of the shorter side (>= 1 px)
    box_pad: float = 0.08  # margin around a box, fraction of its longer side
    core_frac: float = 0.03  # "core": unflooded pixels this deep (fraction of the shorter side)
    min_core_frac: float = 0.01  # a core below this share of the frame: the flood leaked
    hole_frac: float = 0.15  # enclosed holes smaller than this fraction of the mask are filled
    edge_levels: float = 6.0  # the flood never enters pixels whose edge strength exceeds this
    min_box_cover: float = 0.15  # a box prompt's mask covers at least this share of the box
    side_reach: float = 0.15  # ... and comes this close (share of the box) to its sides
    min_box_sides: int = 3  # ... on at least this many of the four sides
    contrast_margin: float = 1.5  # a later hypothesis wins only with this much more contrast
    min_valid_depth: float = 0.2  # depth is used when at least this fraction of pixels has it
    morph_px: int = 5


def depth_metres(depth: np.ndarray | None, depth_scale: float) -> np.ndarray | None:
    """Depth in metres (float32, 0 where unknown), or None without any valid depth."""
    if depth is None:
        return None
    z = depth.astype(np.float32) * (depth_scale if np.issubdtype(depth.dtype, np.integer) else 1)
    z[~np.isfinite(z) | (z <= 0)] = 0
    return z if np.any(z > 0) else None


def _otsu(values: np.ndarray) -> float:
    lo, hi = np.percentile(values, [0.5, 99.5])
    if hi - lo < 1e-6:
        return float(hi)
    hist, edges = np.histogram(values, bins=256, range=(lo, hi))
    p = hist / hist.sum()
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * centres)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * (1 - w0))
    return float(centres[int(np.nanargmax(between))])


def depth_foreground(
    z: np.ndarray, band_m: float, params: InitParams, rng: np.random.Generator
) -> np.ndarray | None:
    """Near-surface pixels (bool) of depth ``z`` in metres, or None when depth does not
    separate a foreground (too little of it, or one depth layer only)."""
    valid = z > 0
    if valid.mean() < params.min_valid_depth:
        return None
    zv = z[valid]
    if zv.size > 50_000:
        zv = zv[rng.choice(zv.size, 50_000, replace=False)]
    t = _otsu(zv)
    near, far = zv[zv <= t], zv[zv > t]
    if near.size < 0.01 * zv.size or far.size < 0.01 * zv.size:
        return None
    if float(np.median(far)) - float(np.median(near)) < band_m:
        return None
    fg = (valid & (z <= t)).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.morph_px,) * 2)
    # closing first: depth holes inside the cloth are pinholes, not background
    fg = cv2.morphologyEx(cv2.morphologyEx(fg, cv2.MORPH_CLOSE, k), cv2.MORPH_OPEN, k)
    return fg > 0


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


def _scaled_points(points: list[tuple[int, int]], ox: int, oy: int, s: float) -> list:
    return [(int((x - ox) * s), int((y - oy) * s)) for x, y in points]


@dataclass
class _Crop:
    """The frame (or box crop) GrabCut runs on, scaled to ``InitParams.side_px``."""

    color: np.ndarray  # the crop at full resolution
    small: np.ndarray  # the crop scaled by ``s``
    origin: tuple[int, int]  # (x, y) of the crop in the frame
    s: float
    inside: np.ndarray | None  # the prompt box in ``small`` (bool), None without a box
    lab: np.ndarray  # ``small`` median-filtered, in CIELAB
    edges: np.ndarray  # edge strength of ``lab``


def _crop(color: np.ndarray, box, params: InitParams) -> _Crop:
    H, W = color.shape[:2]
    ox, oy, cx1, cy1 = 0, 0, W, H
    if box is not None:
        bx0, by0, bx1, by1 = box
        pad = params.box_pad * max(bx1 - bx0, by1 - by0)
        ox, oy = max(0, int(bx0 - pad)), max(0, int(by0 - pad))
        cx1, cy1 = min(W, int(np.ceil(bx1 + pad))), min(H, int(np.ceil(by1 + pad)))
    crop = np.ascontiguousarray(color[oy:cy1, ox:cx1])
    h, w = crop.shape[:2]
    s = min(1.0, params.side_px / max(h, w))
    size = (max(8, int(round(w * s))), max(8, int(round(h * s))))
    small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
    inside = None
    if box is not None:
        hh, ww = small.shape[:2]
        x0, y0 = int((box[0] - ox) * s), int((box[1] - oy) * s)
        x1, y1 = int(np.ceil((box[2] - ox) * s)), int(np.ceil((box[3] - oy) * s))
        inside = np.zeros((hh, ww), bool)
        inside[max(0, y0) : y1, max(0, x0) : x1] = True
        if inside.all():  # the box is the whole frame: its border is the background
            inside = None
    lab = cv2.cvtColor(cv2.medianBlur(small, 5), cv2.COLOR_RGB2LAB)
    return _Crop(crop, small, (ox, oy), s, inside, lab, edge_strength(lab))


def _flood_labels(
    c: _Crop, params: InitParams, seeds: np.ndarray, stop_at_edges: bool = True
) -> np.ndarray:
    """GrabCut labels: ``seeds`` certain background, what the edge-stopped flood from them
    reaches probable background, the rest probable cloth (smaller steps when the flood
    leaves no solid core: it leaked through a weak spot of the cloth's edge)."""
    hh, ww = seeds.shape
    free = np.count_nonzero(~seeds)
    core_px = max(3.0, params.core_frac * min(hh, ww))
    barrier = c.edges > params.edge_levels if stop_at_edges else None
    for step in (params.flood_step, params.flood_step / 2, params.flood_step / 4):
        flooded = flood_background(c.lab, seeds, step, barrier)
        inside = cv2.distanceTransform((~flooded).astype(np.uint8), cv2.DIST_L2, 3)
        if np.count_nonzero(inside > core_px) >= params.min_core_frac * free:
            break
    gc = np.where(flooded, cv2.GC_PR_BGD, cv2.GC_PR_FGD).astype(np.uint8)
    gc[seeds] = cv2.GC_BGD
    return gc


def _hypotheses(c: _Crop, params: InitParams) -> list[tuple[str, np.ndarray]]:
    """Starting labels to try, in order. With a box, the box is the hard constraint: outside
    is background, inside starts as probable cloth ("box"); the alternative floods inward
    from the box's edge, stopped at edges ("box_flood"). Without one, the background is what
    the flood reaches from the frame's border, stopped at edges ("border") or not
    ("border_open": a textured background is full of edges)."""
    hh, ww = c.small.shape[:2]
    if c.inside is not None:
        box_gc = np.where(c.inside, cv2.GC_PR_FGD, cv2.GC_BGD).astype(np.uint8)
        return [("box", box_gc), ("box_flood", _flood_labels(c, params, ~c.inside))]
    seeds = np.zeros((hh, ww), bool)
    b = max(1, int(round(params.border_frac * min(hh, ww))))
    seeds[:b], seeds[-b:], seeds[:, :b], seeds[:, -b:] = True, True, True, True
    return [
        ("border", _flood_labels(c, params, seeds)),
        ("border_open", _flood_labels(c, params, seeds, stop_at_edges=False)),
    ]


def _plausible(mask: np.ndarray, inside: np.ndarray | None, params: InitParams) -> bool:
    """A box prompt's mask covers a fair part of the box and reaches most of its sides."""
    if inside is None or not mask.any():
        return bool(mask.any())
    ys, xs = np.nonzero(inside)
    by0, by1, bx0, bx1 = ys.min(), ys.max(), xs.min(), xs.max()
    if np.count_nonzero(mask & inside) < params.min_box_cover * inside.sum():
        return False
    my, mx = np.nonzero(mask)
    reach_y, reach_x = params.side_reach * (by1 - by0 + 1), params.side_reach * (bx1 - bx0 + 1)
    sides = sum(
        int(gap <= reach)
        for gap, reach in (
            (my.min() - by0, reach_y),
            (by1 - my.max(), reach_y),
            (mx.min() - bx0, reach_x),
            (bx1 - mx.max(), reach_x),
        )
    )
    return sides >= params.min_box_sides


def _grabcut(
    c: _Crop, gc: np.ndarray, prompt: Prompt | None, params: InitParams, min_px: int, seed: int
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """GrabCut from labels ``gc`` on the small crop: (mask on the small crop, mixtures)."""
    hh, ww = gc.shape
    gc = gc.copy()
    ox, oy = c.origin
    radius = max(2, int(round(0.015 * min(hh, ww))))
    pos = _scaled_points(prompt.positive_points if prompt is not None else [], ox, oy, c.s)
    for x, y in _scaled_points(prompt.negative_points, ox, oy, c.s) if prompt else []:
        cv2.circle(gc, (x, y), radius, cv2.GC_BGD, -1)
    for x, y in pos:
        cv2.circle(gc, (x, y), radius, cv2.GC_FGD, -1)
    fg_seed = (gc == cv2.GC_PR_FGD) | (gc == cv2.GC_FGD)
    if np.count_nonzero(fg_seed) < 16 or np.count_nonzero(~fg_seed) < 16:
        return np.zeros((hh, ww), bool), None
    bgm, fgm = np.zeros((1, 13 * _K)), np.zeros((1, 13 * _K))
    cv2.setRNGSeed(seed)  # GrabCut's k-means start draws from OpenCV's global generator
    try:
        cv2.grabCut(c.small, gc, None, bgm, fgm, params.iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # a degenerate colour set (one colour only): nothing to separate
        return np.zeros((hh, ww), bool), None
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return pick_component(fg, pos, max(1, int(min_px * c.s * c.s)), centred=True), (fgm, bgm)


def grabcut_mask(
    color: np.ndarray,
    prompt: Prompt | None,
    box: tuple[float, float, float, float] | None,
    params: InitParams,
    min_px: int,
    seed: int = 0,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """(cloth mask, (cloth, background) mixtures) of an RGB frame from colour alone (module
    docstring; no mixtures when nothing was found). ``box``: the prompt's box or a
    re-initialisation box (None: the whole frame, its border as background). Each starting
    hypothesis runs GrabCut; the first plausible one is kept unless a later plausible one
    follows a clearly stronger edge (boundary contrast)."""
    H, W = color.shape[:2]
    c = _crop(color, box, params)
    plausible: list[tuple[float, np.ndarray, tuple]] = []
    other: list[tuple[float, np.ndarray, tuple]] = []
    for _name, gc in _hypotheses(c, params):
        small_mask, mixtures = _grabcut(c, gc, prompt, params, min_px, seed)
        if mixtures is None or not small_mask.any():
            continue
        found = (boundary_contrast(small_mask, c.edges), small_mask, mixtures)
        (plausible if _plausible(small_mask, c.inside, params) else other).append(found)
    if not plausible and not other:
        return np.zeros((H, W), bool), None
    # the first plausible start, unless a later one follows a clearly stronger edge; with
    # none plausible (a loose box), the one with the strongest edge
    best = plausible[0] if plausible else max(other, key=lambda f: f[0])
    for found in plausible[1:]:
        if found[0] > params.contrast_margin * best[0]:
            best = found
    _, fg, mixtures = best
    fgm, bgm = mixtures
    h, w = c.color.shape[:2]
    ox, oy = c.origin
    pos_full = prompt.positive_points if prompt is not None else []
    up = cv2.resize(fg.astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_LINEAR) > 127
    if c.s < 1 and up.any():
        up = _refine_band(c.color, up, fgm, bgm, max(2, int(np.ceil(1 / c.s))))
        up = pick_component(up, _scaled_points(pos_full, ox, oy, 1), min_px, centred=True)
    up = fill_holes(up, params.hole_frac)
    out = np.zeros((H, W), bool)
    out[oy : oy + h, ox : ox + w] = up
    return out, mixtures


def _refine_band(
    crop: np.ndarray, up: np.ndarray, fgm: np.ndarray, bgm: np.ndarray, band: int
) -> np.ndarray:
    """Re-decide pixels within ``band`` of the up-scaled boundary with the two mixtures."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1,) * 2)
    u8 = up.astype(np.uint8)
    ring = (cv2.dilate(u8, k) > 0) & ~(cv2.erode(u8, k) > 0)
    x = crop[ring].astype(np.float64)
    out = up.copy()
    out[ring] = mixture_log_density(x, fgm) > mixture_log_density(x, bgm)
    return cv2.medianBlur(out.astype(np.uint8) * 255, 5) > 127


def initial_mask(
    frame: Frame,
    prompt: Prompt | None,
    box: tuple[float, float, float, float] | None,
    like: np.ndarray | None,
    band_m: float,
    depth_scale: float,
    params: InitParams,
    min_px: int,
    seed: int = 0,
) -> tuple[np.ndarray, str, tuple[np.ndarray, np.ndarray] | None]:
    """(rough cloth mask, "depth" or "colour", GrabCut's mixtures or None) of ``frame``: the
    near surface of its depth when that separates, else :func:`grabcut_mask`. ``box``: a re-initialisation box
    (default: the prompt's); ``like``: the region to prefer among several (the last good
    mask)."""
    points = prompt.positive_points if prompt is not None else []
    if box is None and prompt is not None:
        box = prompt.box_xyxy
    z = depth_metres(frame.depth, depth_scale)
    if z is not None:
        fg = depth_foreground(z, band_m, params, np.random.default_rng(seed))
        if fg is not None and box is not None:
            inside = np.zeros_like(fg)
            x0, y0, x1, y1 = (int(round(v)) for v in box)
            inside[max(0, y0) : y1, max(0, x0) : x1] = True
            fg &= inside
        if fg is not None:
            fg = pick_component(fg, points, min_px, like=like)
            if fg.any():
                return fg, "depth", None
    mask, mixtures = grabcut_mask(frame.color, prompt, box, params, min_px, seed)
    return mask, "colour", mixtures
