"""Classical cloth segmenter (default, no weights): colour model + depth band + morphology.

Initialisation (first frame, and re-initialisation when the track is lost) is in
:mod:`kerchief.segmentation.init`: the near surface of the depth image, else a flood of the
background from the frame border (or outside a prompt box) followed by GrabCut. The colour
model is then fitted to that first mask.

Per frame after that: the colour look-up table (a quadratic discriminant between a
Gaussian model of the cloth's colour and one of the background,
:mod:`kerchief.segmentation.colour`) marks cloth-coloured pixels; a depth band around the
cloth's last median depth removes things in front of or behind it (pixels without depth
are kept, so holes in the depth never cut the mask); an opening and a closing clean
speckle; and the connected region that continues the previous frame's mask (or holds the
prompt) is kept.

Track loss: a mask that is empty, whose area jumps by more than ``area_jump`` times the
median of the last good areas, or that newly sticks to the frame border is "lost"; the
tracker then goes back to its last good state (colour model, depth reference) and
re-initialises around the last good mask (at most every ``reinit_gap_frames``). Each step
gives each mask its confidence (0..1) and flags for the metrics table.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator

import cv2
import numpy as np

from kerchief.metrics.series import median_of_few
from kerchief.segmentation.base import Prompt, Segmentation, Segmenter, check_frame
from kerchief.segmentation.classical_config import ClassicalConfig
from kerchief.segmentation.colour import ColourModel, MixtureColourModel
from kerchief.segmentation.frame_pass import Backend, FramePass
from kerchief.segmentation.init import initial_mask
from kerchief.segmentation.track import (
    LOST,
    GoodState,
    check_track,
    edge_touch,
    hold_drift,
)
from kerchief.types import Frame

_NOT_GOOD = frozenset({"empty", "area_jump", "border", "reinit_failed"})


class ClassicalTracker:
    """Frame-by-frame state of the classical segmenter (also used by SAM-2 for prompts)."""

    def __init__(
        self, config: ClassicalConfig | None = None, seed: int = 0, backend: Backend = "numba"
    ) -> None:
        self.config = config or ClassicalConfig()
        self.seed = seed
        # the per-frame pass: compiled, or the NumPy/OpenCV reference (the same masks)
        self._pass = FramePass(self.config.morph_px, self.config.min_region_px, backend)
        cfg = self.config
        self._band = (cfg.depth_band_m, cfg.depth_scale, cfg.depth_lead_fraction)
        self.colour: ColourModel | MixtureColourModel = ColourModel()
        self.prev: np.ndarray | None = None
        self.depth_ref: float | None = None  # in the frame's depth units
        self.frames_learnt = 0
        self.frames_seen = 0
        self._seed_points: list[tuple[int, int]] = []
        self._prev_centroid: tuple[float, float] = (0.0, 0.0)
        self._prev_reach: float | None = None
        self._next_shape: tuple[float, float, float] | None = None
        self._areas: deque[int] = deque(maxlen=self.config.area_history)
        self._good: GoodState | None = None
        # a snapshot of the colour model as it is now (None: take one), shared by the good
        # states until the model learns or is replaced (they only ever copy it)
        self._snapshot: ColourModel | MixtureColourModel | None = None
        self._mask_box: tuple[int, int, int, int] | None = None  # the last mask lies in it
        self._mask_area: int | None = None  # the last classified mask's pixel count
        self._last_init = -(10**9)  # frame count of the last (re-)initialisation attempt
        self._kernels_pending = True  # see _load_kernels
        self.last_confidence = math.nan
        self.last_flags = ""
        self.init_method = ""  # "depth" or "colour": how the last initialisation found the cloth

    # -- initialisation -----------------------------------------------------------------
    def _initialise(
        self,
        frame: Frame,
        prompt: Prompt | None,
        box: tuple[float, float, float, float] | None = None,
        like: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float]:
        """(mask, confidence) of a fresh start on ``frame``; the colour model is refitted."""
        self._last_init = self.frames_seen
        self._seed_points = prompt.positive_points if prompt is not None else []
        cfg = self.config
        rough, self.init_method, mixtures = initial_mask(
            frame, prompt, box, like, cfg.depth_band_m, cfg.depth_scale, cfg.init,
            cfg.min_region_px, self.seed,
        )  # fmt: skip
        if not rough.any():
            self.frames_seen += 1
            return rough, 0.0
        # a colour-only start tracks with GrabCut's mixtures (many-coloured cloth and scenes);
        # a depth start with the two Gaussians (the depth band does the rest)
        self.colour = ColourModel() if mixtures is None else MixtureColourModel(*mixtures)
        self._snapshot = None
        if mixtures is not None:
            self.colour.add_background(frame.color, self._surroundings(rough), self.seed,
                                       self._pass.backend)  # fmt: skip
        self.frames_learnt = 0
        self.prev = None
        self._prev_reach = None
        self._learn(frame, rough)
        self._update_depth_ref(rough, frame.depth)
        agreement = self._agreement(frame, rough)
        if self.init_method == "depth" and self.colour.lut is not None:
            # depth edges are coarse (holes, flying pixels): the colour model just learnt
            # from the rough mask decides the same frame again
            self._pick_region(self._clean(rough), None)
            self._accept_shape()
            mask = self._classify(frame, rough)
            mask = mask if mask.any() else rough
        else:
            mask = rough
            self._pick_region(self._clean(rough), None)
        return mask, agreement

    def _surroundings(self, mask: np.ndarray) -> np.ndarray:
        """Background the tracker will see: the window it classifies around ``mask`` (the
        reach region picking allows), less a margin around the mask itself."""
        ys, xs = np.nonzero(mask)
        h, w = mask.shape
        cy, cx = ys.mean(), xs.mean()
        reach = math.hypot(max(ys.max() - cy, cy - ys.min()), max(xs.max() - cx, cx - xs.min()))
        y0, y1, x0, x1 = self._reach_window(cx, cy, reach, h, w)
        window = np.zeros_like(mask)
        window[y0:y1, x0:x1] = True
        margin = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15))
        return window & ~cv2.dilate(mask.astype(np.uint8), margin).astype(bool)

    def _agreement(self, frame: Frame, mask: np.ndarray) -> float:
        """IoU, around the mask, between the mask and what the colour model (and depth band)
        classify as cloth: how well the model that tracks the next frames reproduces it."""
        if self.colour.lut is None:
            return 0.0
        ys, xs = np.nonzero(mask)
        h, w = mask.shape
        my, mx = (ys.max() - ys.min()) // 4 + 4, (xs.max() - xs.min()) // 4 + 4
        y0, y1 = max(0, ys.min() - my), min(h, ys.max() + my + 1)
        x0, x1 = max(0, xs.min() - mx), min(w, xs.max() + mx + 1)
        win = (slice(y0, y1), slice(x0, x1))
        depth = None if frame.depth is None else frame.depth[win]
        cloth = self._clean(self._candidates(np.ascontiguousarray(frame.color[win]), depth)) > 0
        m = mask[win]
        union = np.count_nonzero(cloth | m)
        return float(np.count_nonzero(cloth & m) / union) if union else 0.0

    # -- per frame ----------------------------------------------------------------------
    def _clean(self, mask: np.ndarray) -> np.ndarray:
        return self._pass.clean(mask)

    def _pick_region(
        self,
        mask_u8: np.ndarray,
        prev: np.ndarray | None,
        offset: tuple[int, int] = (0, 0),
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Keep the regions of the cloth (:func:`~kerchief.segmentation.region_choice.choose`);
        their centroid and reach become the next frame's on :meth:`_accept_shape`."""
        prev_shape = None
        if prev is not None and self._prev_reach is not None:
            prev_shape = (*self._prev_centroid, self._prev_reach)
        mask, shape = self._pass.pick(mask_u8, prev, prev_shape, self._seed_points, offset, out)
        if shape is not None:
            self._next_shape = shape
        return mask

    def _candidates(self, color: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
        """Cloth-coloured pixels the depth band allows, the leading edge included
        (:mod:`kerchief.segmentation.depth_band`)."""
        assert self.colour.lut is not None
        return self._pass.candidates(color, depth, self.colour.lut, self.depth_ref, self._band,
                                     self._prev_reach)  # fmt: skip

    def _update_depth_ref(self, mask: np.ndarray, depth: np.ndarray | None, box=None) -> None:
        if depth is None or not mask.any():
            return
        ref = self._pass.median_depth(mask, depth, box)
        if ref is not None:
            self.depth_ref = ref

    def _learn(self, frame: Frame, mask: np.ndarray, box=None, area: int | None = None) -> None:
        """Add ``mask``'s colours to the model (``box``: where its pixels lie, ``area``:
        their count, if known)."""
        cfg = self.config
        self.frames_seen += 1
        if self.frames_learnt < cfg.learn_frames:
            keep = 1.0
        elif cfg.adapt_every and self.frames_seen % cfg.adapt_every == 0:
            keep = cfg.adapt_keep
        else:
            return
        if (np.count_nonzero(mask) if area is None else area) < 4 * cfg.min_region_px:
            return  # too little cloth to learn from
        if type(self.colour) is ColourModel and self._pass.backend == "numba":
            # the Gaussians need only the classes' sums (a mixture samples their pixels)
            self.colour.learn_sums(self._pass.learning_sums(frame.color, mask, box), keep)
        else:
            cloth, background = self._pass.learning_split(mask)
            self.colour.learn(frame.color, cloth, background, self.seed + self.frames_seen,
                              keep, self._pass.backend)  # fmt: skip
        self._snapshot = None
        self.frames_learnt += 1

    def _reach_window(
        self, cx: float, cy: float, reach: float, h: int, w: int
    ) -> tuple[int, int, int, int]:
        """(y0, y1, x0, x1) the tracker classifies around a mask of centroid (cx, cy) and
        ``reach``: regions kept lie within 1.25 reach + 10 px (see _pick_region), plus the
        morphology's reach so the cleaned mask inside is what the whole frame gives."""
        half = 1.25 * reach + 10.0 + 2 * self.config.morph_px + 4
        y0, y1 = max(0, int(cy - half)), min(h, int(math.ceil(cy + half)) + 1)
        x0, x1 = max(0, int(cx - half)), min(w, int(math.ceil(cx + half)) + 1)
        return y0, y1, x0, x1

    def _window(self, h: int, w: int) -> tuple[int, int, int, int] | None:
        """(y0, y1, x0, x1) around the last mask, or None for the whole frame."""
        if not self.config.roi or self.prev is None or self._prev_reach is None:
            return None
        cx, cy = self._prev_centroid
        y0, y1, x0, x1 = self._reach_window(cx, cy, self._prev_reach, h, w)
        if y1 <= y0 or x1 <= x0 or (y1 - y0) * (x1 - x0) > 0.85 * h * w:
            return None  # not worth it
        return y0, y1, x0, x1

    def _classify(self, frame: Frame, prev: np.ndarray | None) -> np.ndarray:
        h, w = frame.color.shape[:2]
        win = self._window(h, w) if prev is not None else None
        mask = np.zeros((h, w), bool)
        if win is not None:
            y0, y1, x0, x1 = win
            part = mask[y0:y1, x0:x1]  # the kept regions are written into the frame's mask
            self._pass_window(frame, win, prev, part)
            box = self._pass.kept_box  # tight around the kept pixels: touches an inner edge
            inner_edges = box is not None and (  # of the window where it lies on it
                (y0 > 0 and box[0] == y0)
                or (y1 < h and box[1] == y1)
                or (x0 > 0 and box[2] == x0)
                or (x1 < w and box[3] == x1)
            )
            if not inner_edges:
                self._mask_box, self._mask_area = box, self._pass.kept_area
                return mask
            self._next_shape = None  # the window cut the cloth: the whole frame decides
            part[...] = False
        self._pass_window(frame, (0, h, 0, w), prev, mask)
        self._mask_box, self._mask_area = self._pass.kept_box, self._pass.kept_area
        return mask

    def _pass_window(
        self, frame: Frame, win: tuple[int, int, int, int], prev: np.ndarray | None, out
    ) -> None:
        """The per-frame pass over ``win`` of the frame (:meth:`FramePass.window`), its
        regions written into ``out``; the kept regions' shape becomes the next frame's on
        :meth:`_accept_shape`."""
        assert self.colour.lut is not None
        prev_shape = None
        if prev is not None and self._prev_reach is not None:
            prev_shape = (*self._prev_centroid, self._prev_reach)
        _, shape = self._pass.window(frame.color, frame.depth, win, self.colour.lut,
                                     self.depth_ref, self._band, self._prev_reach, prev,
                                     prev_shape, self._seed_points, out)  # fmt: skip
        if shape is not None:
            self._next_shape = shape

    def step(self, frame: Frame, prompt: Prompt | None = None) -> np.ndarray:
        """Mask of one frame; the first call (or any call before a model exists)
        initialises. Sets ``last_confidence`` and ``last_flags``."""
        check_frame(frame)
        cfg = self.config
        if self.colour.lut is None:
            if self.frames_seen - self._last_init < cfg.reinit_gap_frames:
                self.frames_seen += 1  # nothing found lately: retry every few frames only
                return self._finish(np.zeros(frame.color.shape[:2], bool), 0.0, ["empty"])
            mask, confidence = self._initialise(frame, prompt)
            flags = ["init"] if mask.any() else ["empty"]
            mask = self._finish(mask, confidence, flags)
            if self._kernels_pending and mask.any() and self._pass.backend == "numba":
                self._load_kernels(frame)
            return mask
        mask = self._classify(frame, self.prev)
        drift = self.depth_ref is None and self._good is not None and len(self._areas) > 0
        if drift:  # colour alone: a mask running into the background is held
            mask, drift = self._hold_drift(mask)
        area = None if drift else self._mask_area  # the pass counted what it kept
        edge = None if drift else self._pass.kept_edge  # and what of it is on the edge
        touch = None if edge is None else edge / (2 * (mask.shape[0] + mask.shape[1]) - 4)
        flags, confidence = self._check(mask, area, touch)
        if drift:
            flags, confidence = [*flags, "drift"], confidence * 0.5
        lost = not LOST.isdisjoint(flags)
        if not lost and not drift:  # learn only from what is trusted
            self._learn(frame, mask, self._mask_box, area)
        else:
            self.frames_seen += 1
        if not drift and self._pass.depth_counted:  # the pass's median of what it kept
            if area and self._pass.kept_depth is not None:
                self.depth_ref = self._pass.kept_depth
        else:
            self._update_depth_ref(mask, frame.depth, self._mask_box)  # held masks lie inside
        good = self._good
        if lost and good is not None and self.frames_seen - self._last_init > cfg.reinit_gap_frames:
            mask, confidence, flags = self._reinitialise(frame, good, mask, flags)
            area = touch = None
        return self._finish(mask, confidence, flags, area, touch)

    def _hold_drift(self, mask: np.ndarray) -> tuple[np.ndarray, bool]:
        """:func:`~kerchief.segmentation.track.hold_drift`, on colour alone (with depth the
        depth band stops a mask running into the background) once a good state and recent
        good areas exist (what :meth:`step` checks before it asks)."""
        assert self._good is not None
        cfg = self.config
        reference = median_of_few(self._areas)
        return hold_drift(mask, self._good.mask, reference, cfg.drift_growth, cfg.drift_px)

    def _reinitialise(
        self, frame: Frame, good: GoodState, lost_mask: np.ndarray, lost_flags: list[str]
    ) -> tuple[np.ndarray, float, list[str]]:
        """Go back to the last good state and start again around its mask."""
        h, w = frame.color.shape[:2]
        cx, cy, reach = good.shape
        half = 1.25 * reach + 10.0
        box = (max(0.0, cx - half), max(0.0, cy - half), min(w, cx + half), min(h, cy + half))
        frames_seen = self.frames_seen
        mask, agreement = self._initialise(frame, None, box=box, like=good.mask)
        self.frames_seen = frames_seen
        flags, confidence = self._check(mask)
        if mask.any() and not LOST & set(flags):
            return mask, min(confidence, agreement), ["reinit", *flags]
        # no better start: keep the last good model and report what was seen
        self.colour = good.colour.snapshot()
        self._snapshot = None
        self.depth_ref = good.depth_ref
        self.frames_learnt = self.config.learn_frames
        self.prev = good.mask
        self._prev_centroid, self._prev_reach = good.shape[:2], good.shape[2]
        self._next_shape = None
        return lost_mask, 0.0, [*lost_flags, "reinit_failed"]

    def _check(
        self, mask: np.ndarray, area: int | None = None, touch: float | None = None
    ) -> tuple[list[str], float]:
        before = self._good.touch if self._good is not None else 0.0
        return check_track(mask, self._areas, before, self.config, area, touch)

    def _finish(
        self,
        mask: np.ndarray,
        confidence: float,
        flags: list[str],
        area: int | None = None,
        touch: float | None = None,
    ) -> np.ndarray:
        """Accept ``mask`` (``area``: its pixel count, ``touch``: its :func:`edge_touch`, if
        known) as the frame's."""
        area = int(np.count_nonzero(mask)) if area is None else area
        if area:
            self.prev = mask
            self._accept_shape()
        if area and _NOT_GOOD.isdisjoint(flags):
            self._areas.append(area)
            if self._prev_reach is not None:
                shape = (*self._prev_centroid, self._prev_reach)
                if self._snapshot is None:
                    self._snapshot = self.colour.snapshot()
                touch = edge_touch(mask) if touch is None else touch
                self._good = GoodState(self._snapshot, self.depth_ref, mask, shape, touch)
        self.last_confidence = float(min(1.0, max(0.0, confidence)))
        self.last_flags = ";".join(flags)
        return mask

    def _load_kernels(self, frame: Frame) -> None:
        """Classify the first frame once more, for nothing: the per-frame pass's compiled
        kernels load from numba's cache (~60 ms) here, at the start, instead of on the next
        frame, which live cannot hold up. The tracker's state is as it was."""
        self._kernels_pending = False
        kept = self._mask_box, self._mask_area, self._next_shape
        self._classify(frame, self.prev)
        self._mask_box, self._mask_area, self._next_shape = kept

    def _accept_shape(self) -> None:
        if self._next_shape is not None:
            cx, cy, self._prev_reach = self._next_shape
            self._prev_centroid = (cx, cy)
            self._next_shape = None


class ClassicalSegmenter(Segmenter):
    """The embedded default segmenter: no weights, ~ms per frame (see module docstring)."""

    name = "classical"

    def __init__(self, config: ClassicalConfig | None = None, seed: int = 0) -> None:
        self.config = config or ClassicalConfig()
        self.seed = seed

    def segment(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[Segmentation]:
        tracker = ClassicalTracker(self.config, self.seed)
        for i, frame in enumerate(frames):
            if i == 0 and prompt is not None:
                h, w = check_frame(frame)
                prompt.check_inside(w, h)
            mask = tracker.step(frame, prompt if i == 0 else None)
            yield Segmentation(frame, mask, tracker.last_confidence, tracker.last_flags)

    def describe(self) -> dict[str, object]:
        from dataclasses import asdict

        return {"segmenter": self.name, "seed": self.seed, **asdict(self.config)}
