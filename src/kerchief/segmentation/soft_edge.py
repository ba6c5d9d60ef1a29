"""How much of each silhouette pixel the cloth covers: soft mask edges from colour.

A binary mask decides every boundary pixel all or nothing; a camera's boundary pixels mix
the cloth's and the background's colours (the pixel's own footprint, lens blur, JPEG's
half-resolution chroma). Counted all or nothing, the boundary's share of the area — a few
per cent at 320x240, a fraction of that at 1280x720 — depends on where the segmenter puts
its threshold, so the bias depends on the resolution. Here each pixel in a band of
``BAND_PX`` either side of the mask's edge gets the fraction ``alpha`` of the cloth's
colour it holds, ``c = alpha f + (1 - alpha) b``, with ``f`` and ``b`` the local cloth and
background colours (normalised Gaussian means over the sure cloth and sure background
nearby); pixels away from the edge keep 0 or 1, and so does a band pixel where cloth and
background look alike (no contrast to read a fraction from).
"""

from __future__ import annotations

import threading
from typing import Literal

import cv2
import numpy as np

from kerchief.metrics.gauss_kernel import gaussian_taps
from kerchief.metrics.kernel_common import bbox, thread_buffer
from kerchief.segmentation import bitmorph

BAND_PX = 2  # soft band either side of the binary edge
SURE_PX = 3  # sure cloth / background: this far inside / outside the edge
COLOUR_SIGMA_PX = 4.0  # reach of the local colour means
MIN_CONTRAST = 20.0  # |f - b| (8-bit RGB) below which a fraction cannot be read


def _local_mean(img: np.ndarray, where: np.ndarray, k: int) -> np.ndarray:
    """Blurred ``img * where`` (3 channels) and blurred ``where`` as one 4-channel image:
    one blur call for the colour sum and its weight (float64: the compiled path's sums
    agree with it to rounding)."""
    w = where.astype(np.float64)
    stack = np.empty((*where.shape, 4), np.float64)
    np.multiply(img, w[..., None], out=stack[..., :3])
    stack[..., 3] = w
    return cv2.GaussianBlur(stack, (k, k), COLOUR_SIGMA_PX)


Box = tuple[int, int, int, int]  # rows r0:r1, columns c0:c1 (half-open)
_LAST_BOX = threading.local()  # each thread's last coverage box, cleared at its next call


def edge_coverage(
    color: np.ndarray, mask: np.ndarray, backend: Literal["numba", "numpy"] = "numba"
) -> np.ndarray:
    """float32 (H, W) coverage in [0, 1]: the mask's 0/1 away from its edge, the colour
    fraction of the cloth in a band around it (see the module). ``backend``: the compiled
    path (:mod:`kerchief.segmentation.soft_edge_kernel`, the default) or the NumPy
    reference it is tested against."""
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    if backend == "numba":
        return edge_coverage_boxed(color, mask)[0].copy()
    mask = np.asarray(mask, bool)
    if color is None or color.ndim != 3 or not mask.any():
        return mask.astype(np.float32)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    box = _reach(mask.shape, (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1))
    return _coverage_numpy(color, mask, box)


def _reach(shape: tuple[int, ...], mask_box: Box) -> tuple[slice, slice]:
    """The mask's box grown by what the band, sure masks and colour means reach, cut to
    the image: outside it the coverage is the mask's 0."""
    g = BAND_PX + SURE_PX + int(3 * COLOUR_SIGMA_PX) + 2
    (h, w), (r0, r1, c0, c1) = shape, mask_box
    return slice(max(r0 - g, 0), min(r1 + g, h)), slice(max(c0 - g, 0), min(c1 + g, w))


def edge_coverage_boxed(
    color: np.ndarray, mask: np.ndarray, mask_box: Box | None = None
) -> tuple[np.ndarray, Box]:
    """:func:`edge_coverage` by the compiled path, with the box (r0, r1, c0, c1) outside
    which it is 0: the area reads the coverage there only. ``mask_box``: the mask's own
    box (:func:`kerchief.metrics.kernel_common.bbox` of it) when the caller has it.

    The image is the calling thread's own, valid until its next call here (a frame's
    1.2 MB zeroed afresh every call cost more than its coverage's box): copy it to keep
    it; :func:`edge_coverage` returns a fresh one."""
    mask = np.asarray(mask, bool)
    if mask_box is None:
        mask_box = bbox(mask.view(np.uint8))
    if color is None or color.ndim != 3 or mask_box[1] == mask_box[0]:
        return mask.astype(np.float32), tuple(int(v) for v in mask_box)  # type: ignore[return-value]
    from kerchief.segmentation.soft_edge_kernel import CHANNELS, coverage

    rows, cols = box = _reach(mask.shape, mask_box)
    out = _zeroed_output(mask.shape, box)
    img = color[box] if color.dtype == np.uint8 else color[box].astype(np.float32)
    bh, bw = rows.stop - rows.start, cols.stop - cols.start
    size = bh * bw * CHANNELS
    planes = thread_buffer(f"soft_edge_{img.dtype}", size, img.dtype)[:size]
    acc = thread_buffer("soft_edge_acc", 2 * bw * CHANNELS, np.float64)
    out[box] = mask[box]
    rgba = _NO_RGBA
    if img.dtype == np.uint8 and img.shape[2] == 3:  # the planes by whole 32-bit pixels
        rgba = cv2.cvtColor(np.ascontiguousarray(img) if img.strides[1:] != (3, 1) else img,
                            cv2.COLOR_RGB2RGBA).reshape(bh, bw * 4).view(np.uint32)  # fmt: skip
    coverage(bitmorph.pack(mask[box]), bw, _NEAR, _FAR, img, rgba, _TAPS, MIN_CONTRAST,
             out[box], planes.reshape(bh, bw * CHANNELS), acc)  # fmt: skip
    return out, (rows.start, rows.stop, cols.start, cols.stop)


_NEAR = bitmorph.ellipse(2 * BAND_PX + 1)  # the band: dilation less erosion by it
_FAR = bitmorph.ellipse(2 * (BAND_PX + SURE_PX) + 1)  # the sure masks: erosion, dilation
_TAPS = gaussian_taps(COLOUR_SIGMA_PX)
_NO_RGBA = np.empty((0, 0), np.uint32)  # a colour not 8-bit: the planes pixel by pixel


def _zeroed_output(shape: tuple[int, ...], box: tuple[slice, slice]) -> np.ndarray:
    """The thread's float32 coverage image of ``shape``, zero outside ``box``: only the
    last call's box is cleared (the box itself is written whole by the caller)."""
    out = thread_buffer("soft_edge_out", shape[0] * shape[1], np.float32, zero=True)
    out = out[: shape[0] * shape[1]].reshape(shape)
    last = getattr(_LAST_BOX, "box", None)
    if last is not None and last[0] == shape:
        out[last[1]] = 0.0
    elif last is not None:  # another frame size: the buffer's other layout, all cleared
        out[...] = 0.0
    _LAST_BOX.box = (shape, box)
    return out


def _coverage_numpy(color: np.ndarray, mask: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
    """The NumPy reference: OpenCV's morphology and two whole-box colour blurs."""
    m8 = mask[box].astype(np.uint8)
    out = mask.astype(np.float32)
    img = color[box] if color.dtype == np.uint8 else color[box].astype(np.float32)

    def grow(px: int) -> np.ndarray:
        return cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2))

    def shrink(px: int) -> np.ndarray:
        return cv2.erode(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2))

    band = (grow(BAND_PX) > 0) & ~(shrink(BAND_PX) > 0)
    sure_fg = shrink(BAND_PX + SURE_PX) > 0
    sure_bg = ~(grow(BAND_PX + SURE_PX) > 0)
    k = int(2 * round(3 * COLOUR_SIGMA_PX) + 1)
    img = img.astype(np.float32)
    fg, bg = _local_mean(img, sure_fg, k), _local_mean(img, sure_bg, k)
    # the fraction is read in the band only: gather the band's pixels first
    at = np.nonzero(band)
    fg, bg, px = fg[at], bg[at], img[at]
    f_w, b_w = fg[:, 3], bg[:, 3]
    f = fg[:, :3] / np.maximum(f_w, 1e-6)[:, None]
    b = bg[:, :3] / np.maximum(b_w, 1e-6)[:, None]
    d = f - b
    d2 = np.sum(d * d, axis=-1)
    readable = (f_w > 1e-3) & (b_w > 1e-3) & (d2 > MIN_CONTRAST**2)
    alpha = np.sum((px - b) * d, axis=-1) / np.maximum(d2, 1e-6)
    sub = out[box]
    sub[at[0][readable], at[1][readable]] = np.clip(alpha[readable], 0.0, 1.0)
    return out
