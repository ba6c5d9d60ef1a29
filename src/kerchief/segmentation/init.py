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
  ``side_px`` (GrabCut costs ~40 ms per 256 px frame and iteration here, seconds at
  640 px); the pixels near the up-scaled boundary are then decided again at full
  resolution by the same two mixtures. The starting labellings ("hypotheses": the box,
  the box with skin as probable background, floods) and the choice among them are in
  :mod:`kerchief.segmentation.starts`.

A box prompt (or, on re-initialisation, a box around the last good mask) crops the frame
to the box plus a margin: the background models then learn only what surrounds the cloth,
not other surfaces elsewhere in the picture (a floor beside the table the cloth lies on).
"""

from __future__ import annotations

import cv2
import numpy as np

from kerchief.segmentation.base import Prompt
from kerchief.segmentation.colour import mixture_log_density
from kerchief.segmentation.init_params import InitParams
from kerchief.segmentation.regions import fill_holes, pick_component
from kerchief.segmentation.starts import crop, probe_all, scaled_points, settle
from kerchief.types import Frame

__all__ = ["InitParams", "depth_foreground", "depth_metres", "grabcut_mask", "initial_mask"]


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
    hypothesis runs GrabCut's first iterations; the chosen one runs the rest
    (:func:`kerchief.segmentation.starts.settle`)."""
    H, W = color.shape[:2]
    c = crop(color, box, params)
    starts = probe_all(c, prompt, params, min_px, seed)
    if not starts:
        return np.zeros((H, W), bool), None
    fg, mixtures = settle(c, starts, prompt, params, min_px)
    fgm, bgm = mixtures
    h, w = c.color.shape[:2]
    ox, oy = c.origin
    pos_full = prompt.positive_points if prompt is not None else []
    up = cv2.resize(fg.astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_LINEAR) > 127
    if c.s < 1 and up.any():
        up = _refine_band(c.color, up, fgm, bgm, max(2, int(np.ceil(1 / c.s))))
        up = pick_component(up, scaled_points(pos_full, ox, oy, 1), min_px, centred=True)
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
