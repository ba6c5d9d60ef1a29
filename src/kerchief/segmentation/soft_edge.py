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

from typing import Literal

import cv2
import numpy as np

from kerchief.metrics.kernel_common import bbox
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


def _band_masks(m8: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(band, sure cloth, sure background) as 0/1 uint8, what the reference's OpenCV
    dilations and erosions give, on bit-packed rows (:mod:`.bitmorph`)."""
    w = m8.shape[1]
    words = bitmorph.pack(m8)
    near, far = bitmorph.ellipse(2 * BAND_PX + 1), bitmorph.ellipse(2 * (BAND_PX + SURE_PX) + 1)
    band = bitmorph.morph(words, w, near, False) & ~bitmorph.morph(words, w, near, True)
    sure_fg = bitmorph.morph(words, w, far, True)
    sure_bg = ~bitmorph.morph(words, w, far, False)
    return bitmorph.unpack(band, w), bitmorph.unpack(sure_fg, w), bitmorph.unpack(sure_bg, w)


def edge_coverage(
    color: np.ndarray, mask: np.ndarray, backend: Literal["numba", "numpy"] = "numba"
) -> np.ndarray:
    """float32 (H, W) coverage in [0, 1]: the mask's 0/1 away from its edge, the colour
    fraction of the cloth in a band around it (see the module). ``backend``: the compiled
    path (:mod:`kerchief.segmentation.soft_edge_kernel`, the default) or the NumPy
    reference it is tested against."""
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    mask = np.asarray(mask, bool)
    if color is None or color.ndim != 3:
        return mask.astype(np.float32)
    if backend == "numba":  # one compiled scan for the box, not two NumPy reductions
        r0, r1, c0, c1 = bbox(mask.view(np.uint8))
    elif mask.any():
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    else:
        r0 = r1 = 0
    if r1 == r0:
        return mask.astype(np.float32)
    g = BAND_PX + SURE_PX + int(3 * COLOUR_SIGMA_PX) + 2
    h, w = mask.shape
    box = (slice(max(r0 - g, 0), min(r1 + g, h)), slice(max(c0 - g, 0), min(c1 + g, w)))
    m8 = mask[box].astype(np.uint8)
    if backend == "numba":  # zero outside the box: only the box is written
        out = np.zeros(mask.shape, np.float32)
        out[box] = m8
    else:
        out = mask.astype(np.float32)
    img = color[box] if color.dtype == np.uint8 else color[box].astype(np.float32)

    if backend == "numba":  # the four masks from one bit-packed copy of the box
        band, sure_fg, sure_bg = _band_masks(m8)
    else:

        def grow(px: int) -> np.ndarray:
            return cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2))

        def shrink(px: int) -> np.ndarray:
            return cv2.erode(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2))

        band = (grow(BAND_PX) > 0) & ~(shrink(BAND_PX) > 0)
        sure_fg = shrink(BAND_PX + SURE_PX) > 0
        sure_bg = ~(grow(BAND_PX + SURE_PX) > 0)
    k = int(2 * round(3 * COLOUR_SIGMA_PX) + 1)
    if backend == "numba":
        from kerchief.segmentation.soft_edge_kernel import band_fractions

        taps = cv2.getGaussianKernel(k, COLOUR_SIGMA_PX, cv2.CV_64F).ravel().copy()
        acc = np.empty((8, m8.shape[1]))
        planes = np.ascontiguousarray(np.moveaxis(img, -1, 0))  # unit-stride channels
        band_fractions(img, planes, band, sure_fg, sure_bg, taps, MIN_CONTRAST, out[box], acc)
        return out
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
