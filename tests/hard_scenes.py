"""Synthetic hard scenes with exact truth, built from the measured colours of real failures.

``satin_dress``: a pale satin dress on a studio backdrop, in the CIELAB values (OpenCV's
8-bit scale) measured on the real photos where the border flood walked into the skirt
(issue 28): backdrop about L 235 a 128 b 127 with a gentle light gradient, skirt about
L 233 a 116 b 115 whose soft shading changes in steps smaller than the flood's tolerance,
and a small embroidered bodice. ``two_objects``: a cloth in the middle and a second object
cut by the frame's border. The truth mask is what the scene was drawn with.
"""

from __future__ import annotations

import cv2
import numpy as np


def _lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.clip(lab, 0, 255).astype(np.uint8), cv2.COLOR_LAB2RGB)


def satin_dress(w: int = 480, h: int = 640, seed: int = 0):
    """(RGB frame, truth mask, box prompt "x0,y0,x1,y1" around the dress)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    lab = np.empty((h, w, 3), np.float32)
    lab[..., 0] = 235 + 6 * (yy / h - 0.5) - 3 * (xx / w - 0.5)  # backdrop light gradient
    lab[..., 1], lab[..., 2] = 128, 127
    cx = w / 2
    top, waist, hem = 0.12 * h, 0.38 * h, 0.9 * h
    bodice_half = 0.11 * w
    # skirt: a flared trapezoid from the waist to the hem, with a wavy hem line
    t = np.clip((yy - waist) / (hem - waist), 0, 1)
    half = bodice_half * 1.1 + t * 0.28 * w
    hem_y = hem + 0.015 * h * np.sin(xx / w * 9 * np.pi)
    skirt = (yy >= waist) & (yy <= hem_y) & (np.abs(xx - cx) <= half)
    bodice = (yy >= top) & (yy < waist) & (np.abs(xx - cx) <= bodice_half)
    truth = skirt | bodice
    # soft satin shading: smooth folds, under the flood's 5-level step between neighbours
    fold = 9 * np.sin((xx - cx) / (0.045 * w)) * (0.4 + t) - 6 * t
    lab[..., 0] = np.where(skirt, 233 + fold, lab[..., 0])
    lab[..., 1] = np.where(skirt, 116, lab[..., 1])
    lab[..., 2] = np.where(skirt, 115, lab[..., 2])
    # embroidered bodice: a solid, textured core
    pattern = (np.sin(xx / 3.0) * np.sin(yy / 3.0) > 0.2).astype(np.float32)
    lab[..., 0] = np.where(bodice, 205 - 45 * pattern, lab[..., 0])
    lab[..., 1] = np.where(bodice, 120 + 10 * pattern, lab[..., 1])
    lab[..., 2] = np.where(bodice, 112 + 20 * pattern, lab[..., 2])
    lab += rng.normal(0, 0.8, lab.shape).astype(np.float32)
    rgb = cv2.GaussianBlur(_lab_to_rgb(lab), (3, 3), 0)  # a lens, not aliased edges
    ys, xs = np.nonzero(truth)
    pad = 0.04 * max(w, h)
    box = (
        max(0, xs.min() - pad),
        max(0, ys.min() - pad),
        min(w, xs.max() + pad),
        min(h, ys.max() + pad),
    )
    return rgb, truth, ",".join(str(int(round(v))) for v in box)


def two_objects(w: int = 640, h: int = 480, seed: int = 1):
    """(RGB frame, truth mask of the centred cloth): a second, larger object is cut by the
    frame's left border."""
    rng = np.random.default_rng(seed)
    rgb = np.empty((h, w, 3), np.float32)
    rgb[:] = (150, 140, 120)  # a table
    rgb += rng.normal(0, 3, rgb.shape)
    truth = np.zeros((h, w), np.uint8)
    cv2.ellipse(truth, (w // 2 + 20, h // 2), (110, 80), 15, 0, 360, 1, -1)
    truth = truth > 0
    rgb[truth] = (200, 40, 50)  # a red cloth in the middle
    other = np.zeros((h, w), np.uint8)
    cv2.rectangle(other, (0, 60), (150, 420), 1, -1)
    rgb[other > 0] = (40, 60, 170)  # a blue box cut by the border
    rgb = np.clip(rgb + rng.normal(0, 2, rgb.shape), 0, 255).astype(np.uint8)
    return cv2.GaussianBlur(rgb, (3, 3), 0), truth


SKIN_RGB = (224, 172, 140)  # a light skin tone, inside both published skin rules
NAVY_RGB = (40, 55, 110)
BEIGE_RGB = (205, 170, 135)  # a camel coat: skin-coloured to a pixel rule


def dress_on_a_figure(garment_rgb=NAVY_RGB, w: int = 480, h: int = 640, seed: int = 0):
    """(RGB frame, truth mask of the dress, box prompt around it): a figure on a grey
    street whose bare arms hang against the dress and whose neck and legs leave it at the
    top and bottom, all inside the box a user draws around the dress (the CCP photos)."""
    rng = np.random.default_rng(seed)
    rgb = np.empty((h, w, 3), np.float32)
    yy = np.mgrid[0:h, 0:w][0].astype(np.float32)
    rgb[:] = (128, 126, 122)
    rgb += (yy / h - 0.5)[..., None] * 20  # light falling off down the street
    cx = w // 2
    skin = np.zeros((h, w), np.uint8)
    cv2.ellipse(skin, (cx, 95), (38, 50), 0, 0, 360, 1, -1)  # head
    cv2.rectangle(skin, (cx - 14, 130), (cx + 14, 175), 1, -1)  # neck
    cv2.rectangle(skin, (cx - 100, 185), (cx - 60, 430), 1, -1)  # arms against the dress
    cv2.rectangle(skin, (cx + 60, 185), (cx + 100, 430), 1, -1)
    cv2.rectangle(skin, (cx - 50, 460), (cx - 22, 610), 1, -1)  # legs out of its hem
    cv2.rectangle(skin, (cx + 22, 460), (cx + 50, 610), 1, -1)
    dress = np.zeros((h, w), np.uint8)
    pts = np.array([[cx - 60, 165], [cx + 60, 165], [cx + 88, 480], [cx - 88, 480]], np.int32)
    cv2.fillPoly(dress, [pts], 1)
    truth = dress > 0
    shade = 1 + 0.08 * np.sin(np.mgrid[0:h, 0:w][1] / 9.0)  # folds
    rgb[skin > 0] = SKIN_RGB
    rgb[truth] = np.array(garment_rgb, np.float32)[None, :] * shade[truth][:, None]
    rgb = np.clip(rgb + rng.normal(0, 2.5, rgb.shape), 0, 255).astype(np.uint8)
    ys, xs = np.nonzero(truth)
    pad = 0.03 * max(w, h)
    box = (xs.min() - pad, ys.min() - pad, xs.max() + 1 + pad, ys.max() + 1 + pad)
    return cv2.GaussianBlur(rgb, (3, 3), 0), truth, ",".join(str(int(v)) for v in box)
