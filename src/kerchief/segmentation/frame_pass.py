"""The classical tracker's per-frame pass over its window: cloth-coloured pixels the depth
band allows, closing and opening, and the regions that continue the last mask.

Two backends give the same masks bit for bit: ``"numba"`` (the default: the whole window
pass in one compiled call, :func:`kerchief.segmentation.region_kernel.window_pass`) and
``"numpy"``, the NumPy/OpenCV reference it is tested against
(tests/segmentation/test_track_kernel.py).
"""

from __future__ import annotations

import math
import threading
from typing import Literal

import cv2
import numpy as np

from kerchief.metrics.kernel_common import bbox, thread_buffer
from kerchief.segmentation import bitmorph
from kerchief.segmentation import region_kernel as rk
from kerchief.segmentation import track_kernel as tk
from kerchief.segmentation.depth_band import band_limits, depth_band, gate
from kerchief.segmentation.region_choice import Regions, Shape, choose, kept_extent

Backend = Literal["numba", "numpy"]
_NO_DEPTH = np.zeros((1, 1), np.uint16)
_NO_PREV = np.zeros((1, 1), bool)
_NO_SEEDS = np.zeros((0, 2), np.int64)
_LEARN_PX = 9  # colours are learnt this far inside / outside a mask: its boundary mixes both


class FramePass:
    """Per-frame classification, cleaning and region picking of the classical tracker."""

    def __init__(self, morph_px: int, min_region_px: int, backend: Backend = "numba") -> None:
        if backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
        self.backend = backend
        # (y0, y1, x0, x1) in the frame of the regions the last pick kept, None if none,
        # and their pixel count
        self.kept_box: tuple[int, int, int, int] | None = None
        self.kept_area = 0
        # their median depth, where the pass counted it (depth_counted)
        self.kept_depth: float | None = None
        self.depth_counted = False
        # with the compiled window pass, the kept pixels on the frame's edge (as
        # track.edge_touch counts them), None where the pass did not count them
        self.kept_edge: int | None = None
        self._scratch_key: tuple[int, int, int] | None = None
        self._scratch_arrays: tuple = ()
        self.min_region_px = min_region_px
        self.kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (morph_px, morph_px))
        self._element = bitmorph.ellipse(morph_px)
        self._learn_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_LEARN_PX, _LEARN_PX))

    # -- colour learning ----------------------------------------------------------------
    def learning_split(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cloth, background) bool: the pixels a colour model learns from, the mask eroded
        and what lies outside it dilated, by a ``_LEARN_PX`` ellipse (OpenCV's borders)."""
        m = mask.astype(np.uint8, copy=False)
        if self.backend == "numpy":
            cloth = cv2.erode(m, self._learn_kernel).astype(bool)
            return cloth, ~cv2.dilate(m, self._learn_kernel).astype(bool)
        w, el = m.shape[1], bitmorph.ellipse(_LEARN_PX)
        words = bitmorph.pack(m)
        cloth = bitmorph.unpack(bitmorph.morph(words, w, el, True), w).view(bool)
        near = bitmorph.unpack(bitmorph.morph(words, w, el, False), w).view(bool)
        return cloth, ~near

    def learning_sums(self, color: np.ndarray, mask: np.ndarray, box=None) -> np.ndarray:
        """(2, 10) int64: :func:`~kerchief.segmentation.colour.class_sums` of
        :meth:`learning_split`'s (cloth, background) without either mask made: the mask's
        box (``box`` (y0, y1, x0, x1), tight around its pixels, or None) eroded and dilated
        with a margin of the element's reach (OpenCV's borders then apply only at the
        frame's), the background the whole frame less the dilated mask (integer sums)."""
        from kerchief.segmentation.colour import class_sums

        h, w = mask.shape
        if w > tk.CLASS_SUMS_MAX_WIDTH:
            return class_sums(color, *self.learning_split(mask), self.backend)
        y0, y1, x0, x1 = box if box is not None else bbox(mask.view(np.uint8))
        r = _LEARN_PX // 2
        y0, y1, x0, x1 = max(0, y0 - r), min(h, y1 + r), max(0, x0 - r), min(w, x1 + r)
        words, el = bitmorph.pack(mask[y0:y1, x0:x1]), bitmorph.ellipse(_LEARN_PX)
        cloth = bitmorph.morph(words, x1 - x0, el, True)
        near = bitmorph.morph(words, x1 - x0, el, False)
        out = np.zeros((3, 10), np.int64)
        tk.learning_sums(np.ascontiguousarray(color), y0, x0, cloth, near, x1 - x0, out)
        out[1] = out[2] - out[1]
        return out[:2]

    # -- candidates: colour and depth band ----------------------------------------------
    def candidates(
        self,
        color: np.ndarray,
        depth: np.ndarray | None,
        lut: np.ndarray,
        depth_ref: float | None,
        band: tuple[float, float, float],
        reach_px: float | None,
    ) -> np.ndarray:
        """Cloth-coloured pixels (uint8 0/1 or bool) the depth band allows, the leading
        edge behind it included (:mod:`kerchief.segmentation.depth_band`); ``band`` =
        (half width in m, metres per depth unit, leading-edge share of the reach)."""
        band_m, depth_scale, lead_fraction = band
        if self.backend == "numpy":
            from kerchief.segmentation.colour import lut_index

            cloth = lut[lut_index(color)]
            inside = depth_band(depth, depth_ref, band_m, depth_scale)
            return gate(cloth, inside, reach_px, lead_fraction)
        h, w = color.shape[:2]
        words = self._candidate_words(color, depth, (0, h, 0, w), lut, depth_ref, band, reach_px)
        return bitmorph.unpack(words, w)

    def _candidate_words(self, color, depth, win, lut, depth_ref, band, reach_px) -> np.ndarray:
        """:meth:`candidates` of the window (y0, y1, x0, x1) of the frame's ``color`` and
        ``depth``, packed (:mod:`~kerchief.segmentation.bitmorph`'s layout): the frame is
        read in place, no copy of the window."""
        y0, y1, x0, x1 = win
        h, w = y1 - y0, x1 - x0
        nw = (w + 63) // 64
        words = thread_buffer("candidate_words", h * nw, np.uint64)[: h * nw].reshape(h, nw)
        lag = thread_buffer("lag", h * w, np.int64)
        cells = thread_buffer("cells", w, np.uint16)
        row = thread_buffer("candidate_row", 192 * nw, np.bool_)
        args = _candidate_args(color, depth, win, lut, depth_ref, band, reach_px)
        tk.candidate_words(*args, words, lag, cells, row)
        return words

    def window(
        self,
        color: np.ndarray,
        depth: np.ndarray | None,
        win: tuple[int, int, int, int],
        lut: np.ndarray,
        depth_ref: float | None,
        band: tuple[float, float, float],
        reach_px: float | None,
        prev: np.ndarray | None,
        prev_shape: Shape | None,
        seeds: list[tuple[int, int]],
        out: np.ndarray,
    ) -> tuple[np.ndarray, Shape | None]:
        """The whole pass over the window (y0, y1, x0, x1) of a frame: :meth:`candidates`,
        :meth:`clean` and :meth:`pick` (``prev``: the previous frame's mask, whole), the
        kept regions written into ``out`` (the window's zeroed bool array). The compiled
        backend reads the frame in place and keeps the window packed throughout."""
        y0, y1, x0, x1 = win
        if self.backend == "numpy":
            c = np.ascontiguousarray(color[y0:y1, x0:x1])
            d = None if depth is None else depth[y0:y1, x0:x1]
            cleaned = self.clean(self.candidates(c, d, lut, depth_ref, band, reach_px))
            p = None if prev is None else prev[y0:y1, x0:x1]
            return self.pick(cleaned, p, prev_shape, seeds, (x0, y0), out)
        self.kept_box, self.kept_area, self.depth_counted, self.kept_edge = None, 0, False, None
        h, w = y1 - y0, x1 - x0
        has_prev = prev is not None and prev_shape is not None
        cx, cy, reach = prev_shape if has_prev else (0.0, 0.0, 0.0)
        seeds_arr = _NO_SEEDS if not seeds else np.array(seeds, np.int64).reshape(-1, 2) - (x0, y0)
        counted = depth is not None and depth.dtype == np.uint16
        scratch = self._scratch(color.shape[0], color.shape[1])
        status, area, ky0, ky1, kx0, kx1, kcx, kcy, kreach, k, lo, hi, edge = rk.window_pass(
            *_candidate_args(color, depth, win, lut, depth_ref, band, reach_px), h,
            *scratch[:4], *self._element, *scratch[4:7], prev if has_prev else _NO_PREV,
            has_prev, cx, cy, reach, seeds_arr, self.min_region_px, out,
            depth if counted else _NO_DEPTH, counted, *scratch[7:])  # fmt: skip
        if status == 0:
            return out, None
        if status == 1:
            self.kept_box, self.kept_area, self.kept_edge = (ky0, ky1, kx0, kx1), area, edge
            if counted:
                self.kept_depth, self.depth_counted = _middle_value(k, lo, hi), True
            return out, (kcx, kcy, kreach)
        nw = (w + 63) // 64  # many regions kept: chosen in NumPy's order from the pass's words
        words = scratch[6][: h * nw].reshape(h, nw)
        seeds = [(x - x0, y - y0) for x, y in seeds]
        return self._pick_words(words, w, prev, (y0, x0), (x0, y0), prev_shape, seeds, out,
                                depth if counted else None)  # fmt: skip

    def _scratch(self, frame_h: int, frame_w: int) -> tuple:
        """The compiled pass's flat scratch for windows of a frame_h x frame_w frame, the
        thread's (:func:`~kerchief.metrics.kernel_common.thread_buffer`) looked up once per
        thread and frame size: candidate words, lag, cells, row; the morphology's rows and
        two results; runs, parent and depth counts."""
        key = (threading.get_ident(), frame_h, frame_w)
        if self._scratch_key != key:
            nw = (frame_w + 63) // 64
            words, most = frame_h * nw, frame_h * (frame_w // 2 + 1)
            self._scratch_arrays = (
                thread_buffer("candidate_words", words, np.uint64),
                thread_buffer("lag", frame_h * frame_w, np.int64),
                thread_buffer("cells", frame_w, np.uint16),
                thread_buffer("candidate_row", 192 * nw, np.bool_),
                thread_buffer("morph_rows", self._element[2].size * words, np.uint64),
                thread_buffer("morph_a", words, np.uint64),
                thread_buffer("morph_b", words, np.uint64),
                thread_buffer("runs", 4 * most, np.int32),
                thread_buffer("parent", most + 1, np.int32),
                thread_buffer("paint_counts", 4 * 65536, np.int64, zero=True),
            )
            self._scratch_key = key
        return self._scratch_arrays

    # -- cleaning -----------------------------------------------------------------------
    def clean(self, mask: np.ndarray) -> np.ndarray:
        """Closing then opening by the ellipse (uint8 0/1): closing first, so pinholes
        (pixels whose noise crossed the colour boundary) do not grow into gaps."""
        m = mask.astype(np.uint8, copy=False)
        if self.backend == "numpy":
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self.kernel)
            return cv2.morphologyEx(m, cv2.MORPH_OPEN, self.kernel)
        w = m.shape[1]
        return bitmorph.unpack(bitmorph.close_open(bitmorph.pack(m), w, self._element), w)

    # -- regions ------------------------------------------------------------------------
    def pick(
        self,
        mask_u8: np.ndarray,
        prev: np.ndarray | None,
        prev_shape: Shape | None,
        seeds: list[tuple[int, int]],
        offset: tuple[int, int] = (0, 0),
        out: np.ndarray | None = None,
    ) -> tuple[np.ndarray, Shape | None]:
        """(the kept regions as a bool mask of ``mask_u8``'s size, their shape or None)
        (:func:`~kerchief.segmentation.region_choice.choose`); ``offset`` (x, y) of the
        window in the frame; ``out``: the (zeroed) bool array to write the mask into, e.g.
        the window of a frame's mask."""
        out = np.zeros(mask_u8.shape, bool) if out is None else out
        self.kept_box, self.kept_area, self.depth_counted, self.kept_edge = None, 0, False, None
        # seeds are frame pixels; the labels are the window's
        seeds = [(x - offset[0], y - offset[1]) for x, y in seeds]
        if self.backend == "numpy":
            return self._pick_numpy(mask_u8, prev, prev_shape, seeds, offset, out)
        words = bitmorph.pack(mask_u8.astype(np.uint8, copy=False))
        return self._pick_words(words, mask_u8.shape[1], prev, (0, 0), offset, prev_shape,
                                seeds, out)  # fmt: skip

    def _pick_words(self, words, w, prev, prev_at, offset, prev_shape, seeds, out, depth=None):
        """:meth:`pick` of a packed mask whose window lies at ``offset`` (x, y) in the
        frame; ``prev``'s window at ``prev_at`` (row, column); ``seeds`` in window pixels;
        with the frame's uint16 ``depth``, the kept pixels' median depth goes to
        ``kept_depth`` as it is painted (:meth:`median_depth`'s value)."""
        h = words.shape[0]
        most = h * (w // 2 + 1)
        runs = thread_buffer("runs", 4 * most, np.int32)[: 4 * most].reshape(most, 4)
        parent = thread_buffer("parent", most + 1, np.int32)
        has_prev = prev is not None and prev_shape is not None
        prev_arr = prev if has_prev else np.zeros((1, 1), bool)
        py0, px0 = prev_at if has_prev else (0, 0)
        nr, n, stats, first, overlap = rk.label(words, w, prev_arr, py0, px0, has_prev, runs,
                                                parent)  # fmt: skip
        if n == 0:
            return out, None
        has_depth = depth is not None
        counts = thread_buffer("paint_counts", 4 * 65536, np.int64, zero=True)
        counts = counts[: 4 * 65536].reshape(4, 65536)
        shape_arr = np.array(prev_shape if has_prev else (0.0, 0.0, 0.0))
        seeds_arr = np.array(seeds, np.int64).reshape(-1, 2)
        status, area, y0, y1, x0, x1, cx, cy, reach, k, lo, hi, _ = rk.choose_paint(
            runs, nr, stats, first, overlap, has_prev, shape_arr, seeds_arr, offset[0],
            offset[1], self.min_region_px, out, depth if has_depth else _NO_DEPTH, has_depth,
            counts, -1, -1)  # fmt: skip
        if status == 0:
            return out, None
        if status == 1:
            self.kept_box, self.kept_area = (y0, y1, x0, x1), area
            if has_depth:
                self.kept_depth, self.depth_counted = _middle_value(k, lo, hi), True
            return out, (cx, cy, reach)
        return self._pick_many(runs, nr, stats, first, overlap, has_prev, prev_shape, seeds,
                               offset, out, depth)  # fmt: skip

    def _pick_many(self, runs, nr, stats, first, overlap, has_prev, prev_shape, seeds, offset,
                   out, depth):  # fmt: skip
        """:meth:`_pick_words`' regions chosen by
        :func:`~kerchief.segmentation.region_choice.choose` (several regions kept: their
        centroid summed in NumPy's order)."""
        n = stats.shape[0]
        order = np.argsort(first, kind="stable")  # OpenCV's numbering: first 2x2 block
        rank = np.empty(n + 1, np.int64)
        rank[0] = 0
        rank[1 + order] = np.arange(1, n + 1)
        st = stats[order]
        areas = st[:, 0]
        centroids = np.stack([st[:, 5] / areas, st[:, 6] / areas], axis=1)
        if offset != (0, 0):
            centroids = centroids + np.array(offset, dtype=np.float64)
        regions = Regions(areas, st[:, 1] + offset[0], st[:, 2] + offset[1],
                          st[:, 3] - st[:, 1] + 1, st[:, 4] - st[:, 2] + 1, centroids,
                          overlap[order] if has_prev else None)  # fmt: skip
        found = runs[:nr]

        def label_at(y: int, x: int) -> int:
            hit = (found[:, 0] == y) & (found[:, 1] <= x) & (x < found[:, 2])
            return int(rank[found[hit, 3][0]]) if hit.any() else 0

        keep, shape = choose(regions, prev_shape, label_at, seeds, self.min_region_px)
        if depth is None:
            rk.paint(runs, nr, keep[rank], out)
        else:
            counts = thread_buffer("paint_counts", 4 * 65536, np.int64, zero=True)
            counts = counts[: 4 * 65536].reshape(4, 65536)
            k, lo, hi = rk.paint_depth(runs, nr, keep[rank], out, depth, offset[1], offset[0],
                                       counts)  # fmt: skip
            self.kept_depth, self.depth_counted = _middle_value(k, lo, hi), True
        self.kept_box, self.kept_area = kept_extent(regions, keep)
        return out, shape

    def _pick_numpy(self, mask_u8, prev, prev_shape, seeds, offset, out):
        # 16-bit labels where they cannot overflow (an 8-connected mask has at most one
        # component per 2x2 block): half the labelling time of 32-bit ones
        ltype = cv2.CV_16U if mask_u8.size <= 4 * 65535 else cv2.CV_32S
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(
            mask_u8, connectivity=8, ltype=ltype
        )
        if n <= 1:
            return out, None
        if offset != (0, 0):  # a window of the frame: statistics in frame coordinates
            centroids = centroids + np.array(offset, dtype=np.float64)
            stats = stats.copy()
            stats[:, cv2.CC_STAT_LEFT] += offset[0]
            stats[:, cv2.CC_STAT_TOP] += offset[1]
        overlap = None
        if prev is not None and prev_shape is not None:
            # overlap counted on every other row and column: 4x cheaper, and the reach
            # test catches regions a sparse count might miss
            overlap = np.bincount(labels[::2, ::2][prev[::2, ::2]], minlength=n)[1:]
        s = stats[1:]
        regions = Regions(s[:, cv2.CC_STAT_AREA].astype(np.int64), s[:, cv2.CC_STAT_LEFT],
                          s[:, cv2.CC_STAT_TOP], s[:, cv2.CC_STAT_WIDTH],
                          s[:, cv2.CC_STAT_HEIGHT], centroids[1:], overlap)  # fmt: skip
        h, w = labels.shape

        def label_at(y: int, x: int) -> int:
            return int(labels[y, x]) if 0 <= y < h and 0 <= x < w else 0

        keep, shape = choose(regions, prev_shape, label_at, seeds, self.min_region_px)
        out[...] = keep[labels]
        self.kept_box, self.kept_area = kept_extent(regions, keep)
        return out, shape

    # -- the cloth's depth --------------------------------------------------------------
    def median_depth(self, mask: np.ndarray, depth: np.ndarray, box=None) -> float | None:
        """Median of the mask's positive (finite) depths, None if it has none; ``box``
        (y0, y1, x0, x1): where the mask's pixels lie, if known."""
        if self.backend == "numba" and depth.dtype == np.uint16:
            h, w = mask.shape
            y0, y1, x0, x1 = box if box is not None else (0, h, 0, w)
            counts = thread_buffer("depth_counts", 65536, np.int64, zero=True)
            return _middle_value(*rk.median_depth(depth, mask, y0, y1, x0, x1, counts))
        z = depth[mask]
        z = z[z > 0] if np.issubdtype(z.dtype, np.integer) else z[np.isfinite(z) & (z > 0)]
        return float(np.median(z)) if z.size else None


def _middle_value(n: int, lo: float, hi: float) -> float | None:
    """The median of n values from the two middle ones (None for none)."""
    if n == 0:
        return None
    return float(hi if n % 2 else (lo + hi) / 2.0)


def _candidate_args(color, depth, win, lut, depth_ref, band, reach_px) -> tuple:
    """:func:`~kerchief.segmentation.track_kernel.candidate_words`' arguments up to ``w``
    (its scratch follows) for the window (y0, y1, x0, x1) of the frame."""
    band_m, depth_scale, lead_fraction = band
    y0, y1, x0, x1 = win
    has_depth = depth is not None and depth_ref is not None
    lead_px = 0.0 if reach_px is None else lead_fraction * reach_px
    lead = math.ceil(lead_px) if lead_px >= 1.0 else 0
    if not has_depth:
        zero = np.uint16(0)  # the no-depth version is the uint16 one
        depth_arr, dy0, dx0, lo, hi, behind, float_depth = _NO_DEPTH, 0, 0, zero, zero, zero, False
    else:
        lo, hi, behind, float_depth = band_limits(depth.dtype, depth_ref, band_m, depth_scale)
        depth_arr, dy0, dx0 = depth, y0, x0
        if float_depth and depth.dtype != np.float32:  # the reference compares float32
            depth_arr, dy0, dx0 = depth[y0:y1, x0:x1].astype(np.float32), 0, 0
    color, depth_arr = np.ascontiguousarray(color), np.ascontiguousarray(depth_arr)
    return (color, y0, x0, lut, depth_arr, dy0, dx0, has_depth, float_depth, lo, hi,
            behind, lead, x1 - x0)  # fmt: skip
