"""Starting hypotheses of the colour initialisation (GrabCut) and the choice among them.

Each start is a labelling for GrabCut: with a box, the box itself ("box": outside certain
background, inside probable cloth), the same with skin-coloured pixels as probable
background ("box_skin": faces, arms and legs inside a box around a garment on a person), and
a flood inward from the box edge stopped at edges ("box_flood"); only when the flood would
be chosen or nothing is plausible, the same flood with the edges' small gaps closed
("box_flood_sealed": a faint outline with breaks), and only when still nothing is
plausible, the box with what is coloured like its surroundings as probable background
("box_surround": a box holding more table than cloth); without a box, the edge-stopped
flood from the frame border ("border") and the unstopped one ("border_open"). Every start
runs GrabCut's first ``probe_iterations`` (:func:`probe_all`); :func:`settle` chooses one by
plausibility and boundary contrast, none of it looking at a reference, and runs the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from kerchief.segmentation.base import Prompt
from kerchief.segmentation.colour import fit_mixture, mixture_log_density
from kerchief.segmentation.init_params import InitParams
from kerchief.segmentation.regions import (
    boundary_contrast,
    edge_strength,
    flood_background,
    pick_component,
    skin_pixels,
)

_K = 5  # Gaussian components per class in OpenCV's GrabCut model (65 doubles)


def scaled_points(points: list[tuple[int, int]], ox: int, oy: int, s: float) -> list:
    return [(int((x - ox) * s), int((y - oy) * s)) for x, y in points]


@dataclass
class Crop:
    """The frame (or box crop) GrabCut runs on, scaled to ``InitParams.side_px``."""

    color: np.ndarray  # the crop at full resolution
    small: np.ndarray  # the crop scaled by ``s``
    origin: tuple[int, int]  # (x, y) of the crop in the frame
    s: float
    inside: np.ndarray | None  # the prompt box in ``small`` (bool), None without a box
    lab: np.ndarray  # ``small`` median-filtered, in CIELAB
    edges: np.ndarray  # edge strength of ``lab``
    skin: np.ndarray  # skin-coloured pixels of ``small``
    params: InitParams
    _surround: np.ndarray | None = None

    def surround(self) -> np.ndarray | None:
        """Pixels of ``small`` in the box coloured like its surroundings (computed on
        first use: most first frames never ask), None without a box."""
        if self.inside is None:
            return None
        if self._surround is None:
            self._surround = _like_surroundings(self.small, self.inside, self.params)
        return self._surround


def crop(color: np.ndarray, box, params: InitParams) -> Crop:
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
    edges = edge_strength(lab)
    return Crop(crop, small, (ox, oy), s, inside, lab, edges, skin_pixels(small), params)


def _like_surroundings(small: np.ndarray, inside: np.ndarray, params: InitParams) -> np.ndarray:
    """Pixels in the box as likely under a colour mixture of what lies outside it as most
    of those outside pixels are (all but the ``surround_quantile`` least likely): where
    the box holds table, not cloth. None of them when too little lies outside."""
    outside = small[~inside].astype(np.float64)
    model = fit_mixture(outside, _K, 0)
    out = np.zeros(inside.shape, bool)
    if model is None:
        return out
    level = np.percentile(mixture_log_density(outside, model), 100 * params.surround_quantile)
    out[inside] = mixture_log_density(small[inside].astype(np.float64), model) >= level
    return out


def flood_labels(
    c: Crop, params: InitParams, seeds: np.ndarray, stop_at_edges: bool = True, seal_px: int = 0
) -> np.ndarray:
    """GrabCut labels: ``seeds`` certain background, what the edge-stopped flood from them
    reaches probable background, the rest probable cloth (smaller steps when the flood
    leaves no solid core: it leaked through a weak spot of the cloth's edge). ``seal_px``:
    gaps in the edges up to this wide are closed first (the flood cannot slip through a
    break in a faint outline)."""
    hh, ww = seeds.shape
    free = np.count_nonzero(~seeds)
    core_px = max(3.0, params.core_frac * min(hh, ww))
    barrier = c.edges > params.edge_levels if stop_at_edges else None
    if barrier is not None and seal_px > 1:
        kernel = np.ones((seal_px, seal_px), np.uint8)
        barrier = cv2.morphologyEx(barrier.astype(np.uint8), cv2.MORPH_CLOSE, kernel) > 0
    for step in (params.flood_step, params.flood_step / 2, params.flood_step / 4):
        flooded = flood_background(c.lab, seeds, step, barrier)
        inside = cv2.distanceTransform((~flooded).astype(np.uint8), cv2.DIST_L2, 3)
        if np.count_nonzero(inside > core_px) >= params.min_core_frac * free:
            break
    gc = np.where(flooded, cv2.GC_PR_BGD, cv2.GC_PR_FGD).astype(np.uint8)
    gc[seeds] = cv2.GC_BGD
    return gc


def hypotheses(c: Crop, params: InitParams) -> list[tuple[str, np.ndarray]]:
    """Starting labels to try, in order. With a box, the box is the hard constraint: outside
    is background, inside starts as probable cloth ("box"); the alternative floods inward
    from the box's edge, stopped at edges ("box_flood"); :func:`sealed_start` and
    :func:`surround_start` are offered later (:func:`probe_all`). Without one, the
    background is what
    the flood reaches from the frame's border, stopped at edges ("border") or not
    ("border_open": a textured background is full of edges)."""
    hh, ww = c.small.shape[:2]
    if c.inside is not None:
        box_gc = np.where(c.inside, cv2.GC_PR_FGD, cv2.GC_BGD).astype(np.uint8)
        starts = [("box", box_gc)]
        skin_gc = _skin_hint(c, box_gc, params)
        if skin_gc is not None:
            starts.append(("box_skin", skin_gc))
        return [*starts, ("box_flood", flood_labels(c, params, ~c.inside))]
    seeds = np.zeros((hh, ww), bool)
    b = max(1, int(round(params.border_frac * min(hh, ww))))
    seeds[:b], seeds[-b:], seeds[:, :b], seeds[:, -b:] = True, True, True, True
    return [
        ("border", flood_labels(c, params, seeds)),
        ("border_open", flood_labels(c, params, seeds, stop_at_edges=False)),
    ]


def surround_start(c: Crop) -> tuple[str, np.ndarray] | None:
    """The fallback when no start is plausible: the box start with what is coloured like
    the box's surroundings as probable background ("box_surround"; a box holding more
    table than cloth), or None without a box or such pixels."""
    like = c.surround()
    if like is None or not like.any():
        return None
    gc = np.where(c.inside, cv2.GC_PR_FGD, cv2.GC_BGD).astype(np.uint8)
    gc[like] = cv2.GC_PR_BGD
    return "box_surround", gc


def _skin_hint(c: Crop, box_gc: np.ndarray, params: InitParams) -> np.ndarray | None:
    """The box start with skin-coloured pixels (faces, arms, legs) as probable background,
    or None when the box holds little skin or so much that the garment is skin-coloured."""
    assert c.inside is not None
    skin = c.skin & c.inside
    share = np.count_nonzero(skin) / np.count_nonzero(c.inside)
    if not 0.01 <= share <= params.max_skin_share:
        return None
    gc = box_gc.copy()
    gc[skin] = cv2.GC_PR_BGD
    return gc


def _skin_only_dropped(c: Crop, plain: np.ndarray, hinted: np.ndarray, params: InitParams) -> bool:
    """The skin hint's mask may replace the plain box start's only when what it leaves out
    is mostly skin-coloured and a minor part of the plain mask (not a beige garment)."""
    dropped = plain & ~hinted
    n = np.count_nonzero(dropped)
    if n > params.max_skin_drop * np.count_nonzero(plain):
        return False
    return n == 0 or np.count_nonzero(dropped & c.skin) >= params.min_skin_dropped * n


def _plausible(mask: np.ndarray, c: Crop, params: InitParams) -> bool:
    """A box prompt's mask covers a fair part of the box and reaches most of its sides; a
    mask that fills nearly the whole box (``full_box_cover``) with more than
    ``max_surround_share`` of it coloured like the box's surroundings is not plausible
    either: GrabCut kept the table the box holds (its cloth model learnt the table too)."""
    inside = c.inside
    if inside is None or not mask.any():
        return bool(mask.any())
    cover = np.count_nonzero(mask & inside)
    if cover < params.min_box_cover * inside.sum():
        return False
    if cover >= params.full_box_cover * inside.sum() and (
        np.count_nonzero(mask & c.surround()) > params.max_surround_share * cover
    ):
        return False  # nearly the whole box, much of it coloured like what surrounds it
    ys, xs = np.nonzero(inside)
    by0, by1, bx0, bx1 = ys.min(), ys.max(), xs.min(), xs.max()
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


@dataclass
class Start:
    """One starting hypothesis after GrabCut's first iterations."""

    name: str
    gc: np.ndarray  # GrabCut's labels so far (small crop)
    models: tuple[np.ndarray, np.ndarray]  # (cloth, background) mixtures so far
    mask: np.ndarray  # the cloth region they give (small crop)
    contrast: float  # mean edge strength along its outline
    plausible: bool


def _seeded(c: Crop, gc: np.ndarray, prompt: Prompt | None) -> np.ndarray:
    """``gc`` with the prompt's points drawn in as certain cloth / background."""
    hh, ww = gc.shape
    gc = gc.copy()
    ox, oy = c.origin
    radius = max(2, int(round(0.015 * min(hh, ww))))
    for x, y in scaled_points(prompt.negative_points, ox, oy, c.s) if prompt else []:
        cv2.circle(gc, (x, y), radius, cv2.GC_BGD, -1)
    for x, y in scaled_points(prompt.positive_points, ox, oy, c.s) if prompt else []:
        cv2.circle(gc, (x, y), radius, cv2.GC_FGD, -1)
    return gc


def _cloth_region(c: Crop, gc: np.ndarray, prompt: Prompt | None, min_px: int) -> np.ndarray:
    ox, oy = c.origin
    pos = scaled_points(prompt.positive_points if prompt is not None else [], ox, oy, c.s)
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return pick_component(fg, pos, max(1, int(min_px * c.s * c.s)), centred=True)


def probe(
    c: Crop,
    name: str,
    gc: np.ndarray,
    prompt: Prompt | None,
    params: InitParams,
    min_px: int,
    seed: int,
) -> Start | None:
    """The first ``probe_iterations`` of GrabCut from labels ``gc`` on the small crop."""
    gc = _seeded(c, gc, prompt)
    fg_seed = (gc == cv2.GC_PR_FGD) | (gc == cv2.GC_FGD)
    if np.count_nonzero(fg_seed) < 16 or np.count_nonzero(~fg_seed) < 16:
        return None
    bgm, fgm = np.zeros((1, 13 * _K)), np.zeros((1, 13 * _K))
    cv2.setRNGSeed(seed)  # GrabCut's k-means start draws from OpenCV's global generator
    iterations = max(1, min(params.probe_iterations, params.iterations))
    try:
        cv2.grabCut(c.small, gc, None, bgm, fgm, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # a degenerate colour set (one colour only): nothing to separate
        return None
    mask = _cloth_region(c, gc, prompt, min_px)
    if not mask.any():
        return None
    contrast = boundary_contrast(mask, c.edges)
    return Start(name, gc, (fgm, bgm), mask, contrast, _plausible(mask, c, params))


def finish(c: Crop, start: Start, prompt: Prompt | None, params: InitParams, min_px: int):
    """The chosen start's remaining GrabCut iterations: (mask on the small crop, mixtures)."""
    rest = params.iterations - max(1, min(params.probe_iterations, params.iterations))
    fgm, bgm = (m.copy() for m in start.models)
    if rest <= 0:
        return start.mask, (fgm, bgm)
    gc = start.gc.copy()
    try:
        cv2.grabCut(c.small, gc, None, bgm, fgm, rest, cv2.GC_EVAL)
    except cv2.error:
        return start.mask, start.models
    mask = _cloth_region(c, gc, prompt, min_px)
    return (mask, (fgm, bgm)) if mask.any() else (start.mask, start.models)


def _stand_in(starts: list[Start], plain: str, hint: str, ok) -> list[Start]:
    """``starts`` without the ``hint`` start, which takes the ``plain`` one's place when it
    is plausible and ``ok(plain mask, hint mask)`` says it changed only what it may."""
    by_name = {s.name: s for s in starts}
    hinted, base = by_name.get(hint), by_name.get(plain)
    if hinted is None:
        return starts
    starts = [s for s in starts if s is not hinted]
    if base is not None and hinted.plausible and ok(base.mask, hinted.mask):
        starts = [hinted if s is base else s for s in starts]
    return starts


def _sealed_adds_cloth(c: Crop, flood: np.ndarray, sealed: np.ndarray, params: InitParams) -> bool:
    """The sealed flood may stand in for the plain one when what it adds to the mask is
    mostly unlike the box's surroundings: cloth the flood reached through a gap in its
    faint outline, not table closed off behind a line drawn or lying across it."""
    added = sealed & ~flood
    n = np.count_nonzero(added)
    like = c.surround()
    return n == 0 or np.count_nonzero(added & like) <= params.max_sealed_surround * n


def choose(c: Crop, starts: list[Start], params: InitParams) -> Start:
    """The first plausible start, unless a later one follows a clearly stronger edge; with
    none plausible (a loose box), the one with the strongest edge. The skin-hinted box
    start stands in for the plain one when it only leaves out skin, the sealed flood for
    the plain flood when it only adds cloth."""
    starts = _stand_in(starts, "box", "box_skin", lambda a, b: _skin_only_dropped(c, a, b, params))
    starts = _stand_in(
        starts, "box_flood", "box_flood_sealed", lambda a, b: _sealed_adds_cloth(c, a, b, params)
    )
    plausible = [s for s in starts if s.plausible]
    if not plausible:
        return max(starts, key=lambda s: s.contrast)
    best = plausible[0]
    for s in plausible[1:]:
        if s.contrast > params.contrast_margin * best.contrast:
            best = s
    return best


def sealed_start(
    c: Crop, flood_gc: np.ndarray, params: InitParams
) -> tuple[str, np.ndarray] | None:
    """The flood from the box edge with the edges' gaps up to ``seal_px`` closed
    ("box_flood_sealed"), when it leaves at least ``min_seal_gain`` more of the box to the
    cloth than the plain flood's labels ``flood_gc`` do; else None."""
    assert c.inside is not None
    sealed_gc = flood_labels(c, params, ~c.inside, seal_px=params.seal_px)
    gain = np.count_nonzero(sealed_gc == cv2.GC_PR_FGD) - np.count_nonzero(
        flood_gc == cv2.GC_PR_FGD
    )
    if gain <= params.min_seal_gain * np.count_nonzero(c.inside):
        return None
    return "box_flood_sealed", sealed_gc


def probe_all(
    c: Crop, prompt: Prompt | None, params: InitParams, min_px: int, seed: int
) -> list[Start]:
    """Every start of :func:`hypotheses` that gave a mask after its probe. GrabCut is the
    cost, so two more are offered only when they can matter: :func:`sealed_start` when the
    plain flood would be chosen or nothing is plausible, then :func:`surround_start` when
    still nothing is plausible."""
    todo = hypotheses(c, params)

    def run(name: str, gc: np.ndarray) -> list[Start]:
        start = probe(c, name, gc, prompt, params, min_px, seed)
        return [] if start is None else [start]

    starts = [s for name, gc in todo for s in run(name, gc)]
    flood_gc = dict(todo).get("box_flood")
    if flood_gc is not None and (
        not any(s.plausible for s in starts) or choose(c, starts, params).name == "box_flood"
    ):
        sealed = sealed_start(c, flood_gc, params)
        starts += run(*sealed) if sealed is not None else []
    fallback = None if any(s.plausible for s in starts) else surround_start(c)
    starts += run(*fallback) if fallback is not None else []
    return starts


def settle(
    c: Crop, starts: list[Start], prompt: Prompt | None, params: InitParams, min_px: int
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The chosen start after all its iterations: (mask on the small crop, mixtures)."""
    chosen = choose(c, starts, params)
    fg, mixtures = finish(c, chosen, prompt, params, min_px)
    plain = next((s for s in starts if s.name == "box"), None)
    if chosen.name == "box_skin" and plain and not _skin_only_dropped(c, plain.mask, fg, params):
        # the hint's later iterations went on into the garment: the plain start after all
        fg, mixtures = finish(c, plain, prompt, params, min_px)
    return fg, mixtures
