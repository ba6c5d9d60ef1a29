"""A tiny renderer of a spinning octagonal-star cloth, with a known mask, for tests and benches.

It is not the synthetic twin (that one lives in ``sim``/``capture`` and renders the
simulated cloth); it draws the star (two squares overlapped at 45 degrees) flat in the
image, red on a dark background, with colour noise, shading, depth noise growing with
Z^2, depth holes, and an optional far-away red distractor.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from kerchief.types import Frame

CLOTH_RGB = (190, 35, 40)
BACKGROUND_RGB = (22, 22, 28)


def star_polygon(cx: float, cy: float, tip_px: float, angle_rad: float) -> np.ndarray:
    """16 vertices of an octagonal star (tips at ``tip_px``, inner vertices where the two
    squares cross) centred on (cx, cy)."""
    side = tip_px * math.sqrt(2.0)
    inner = (side / 2.0) / math.cos(math.pi / 8)
    k = np.arange(16)
    radius = np.where(k % 2 == 0, tip_px, inner)
    theta = angle_rad + k * math.pi / 8
    return np.stack([cx + radius * np.cos(theta), cy + radius * np.sin(theta)], axis=-1)


@dataclass(frozen=True)
class StarScene:
    width: int = 640
    height: int = 480
    depth_m: float = 0.9  # cloth distance
    background_depth_m: float = 2.5
    tip_px: float = 150.0
    spin_rev_per_frame: float = 0.02
    scale_wobble: float = 0.15  # relative change of size over the sequence (unfolding)
    colour_noise: float = 10.0  # std of per-pixel colour noise (levels)
    depth_noise_per_m2: float = 0.002  # depth noise std = this * Z^2 (m)
    hole_fraction: float = 0.03  # fraction of cloth pixels without depth
    distractor: bool = True
    depth_scale: float = 0.001
    fx: float = 600.0
    fy: float = 600.0

    def render(self, index: int, seed: int = 0) -> tuple[Frame, np.ndarray]:
        """Frame ``index`` (RGB uint8, uint16 depth) and its true cloth mask."""
        rng = np.random.default_rng([seed, index])
        h, w = self.height, self.width
        scale = 1.0 + self.scale_wobble * math.sin(index * 0.15)
        poly = star_polygon(
            w / 2 + 10 * math.sin(index * 0.1),
            h / 2 + 6 * math.cos(index * 0.13),
            self.tip_px * scale,
            2 * math.pi * self.spin_rev_per_frame * index,
        )
        truth = np.zeros((h, w), np.uint8)
        cv2.fillPoly(truth, [np.round(poly * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        truth = truth.astype(bool)
        color = np.empty((h, w, 3), np.float32)
        color[:] = BACKGROUND_RGB
        yy, xx = np.mgrid[0:h, 0:w]
        shade = 0.75 + 0.25 * np.cos((xx - w / 2) / w * 3 + index * 0.05)  # folds/lighting
        color[truth] = np.asarray(CLOTH_RGB, np.float32) * shade[truth, None]
        depth_m = np.full((h, w), self.background_depth_m, np.float32)
        depth_m[truth] = self.depth_m
        if self.distractor:
            spot = (xx - 40) ** 2 + (yy - 40) ** 2 < 20**2
            color[spot] = (170, 40, 40)
            depth_m[spot] = self.background_depth_m - 0.2
        color += rng.normal(0.0, self.colour_noise, color.shape).astype(np.float32)
        depth_m += rng.normal(0.0, 1.0, depth_m.shape).astype(np.float32) * (
            self.depth_noise_per_m2 * depth_m**2
        )
        holes = rng.random((h, w)) < self.hole_fraction
        depth = np.round(depth_m / self.depth_scale).astype(np.uint16)
        depth[holes] = 0
        frame = Frame(
            index=index,
            t_ns=index * 33_333_333,
            color=np.clip(color, 0, 255).astype(np.uint8),
            depth=depth,
        )
        return frame, truth

    def frames(self, n: int, seed: int = 0) -> Iterator[tuple[Frame, np.ndarray]]:
        for i in range(n):
            yield self.render(i, seed)
