"""The twin's D435-like rig: two sensors, their extrinsics, the static scene, depth artefacts.

The colour camera sits on the spin axis looking up at the cloth; the depth sensor (the
left IR imager, whose frame the D435's depth is in) is ``p_depth = R^T (p_color - t)``
with ``(R, t)`` the depth-to-colour extrinsics stored in the manifest. The background is a
plane ``background_distance_m`` along the colour axis, textured and lit with a gradient;
both sensors see it (depth included), so unregistered depth under a colour mask reads the
background at the cloth's edge as a real camera's would.

Depth artefacts of an active stereo camera, on top of the Z^2 noise and holes of
:func:`kerchief.twin.render.noisy_depth`: *flying pixels* (a silhouette-edge pixel mixes the
cloth's and the background's depth) and the *IR shadow* (background pixels just left of the
cloth, seen by one IR imager but hidden from the other, have no depth; the band is
``ir_baseline * fx * (1/z_cloth - 1/z_background)`` pixels wide).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from kerchief.capture.manifest import ExtrinsicsModel, IntrinsicsModel
from kerchief.twin.config import TwinCamera, TwinScene
from kerchief.twin.render import NoiseBank, bounding_box, noisy_depth, rasterize

BACKGROUND_COPIES = 4  # pre-drawn noisy background depth frames, one per frame at random


def _pinhole(width: int, height: int, hfov_deg: float) -> IntrinsicsModel:
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return IntrinsicsModel(
        width=width, height=height, fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0
    )


def rotation_xyz(deg: tuple[float, float, float]) -> np.ndarray:
    """Rz @ Ry @ Rx of the three angles (degrees)."""
    ax, ay, az = (math.radians(float(a)) for a in deg)
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)  # fmt: skip
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


class SensorPair:
    """Intrinsics of both sensors and the depth-to-colour transform of a :class:`TwinCamera`."""

    def __init__(self, cam: TwinCamera) -> None:
        self.color = _pinhole(cam.width, cam.height, cam.hfov_deg)
        dw, dh = cam.depth_size
        self.depth = _pinhole(dw, dh, cam.depth_hfov_deg)
        self.rotation = rotation_xyz(cam.depth_to_color_rotation_deg)
        self.translation_m = np.asarray(cam.depth_to_color_translation_m, dtype=float)

    @property
    def extrinsics(self) -> ExtrinsicsModel:
        return ExtrinsicsModel(
            rotation=self.rotation.tolist(), translation_m=self.translation_m.tolist()
        )

    def to_depth_frame(self, p_color: np.ndarray) -> np.ndarray:
        """Points (..., 3) from the colour camera's frame into the depth sensor's."""
        return (np.asarray(p_color) - self.translation_m) @ self.rotation  # R^T (p - t)

    def background_depth_m(self, distance_m: float | None) -> np.ndarray:
        """Per depth pixel, the depth-frame z of the background plane z_color = distance."""
        k = self.depth
        shape = (k.height, k.width)
        if distance_m is None:
            return np.full(shape, np.inf, dtype=np.float32)
        u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
        ray_d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(shape)], axis=-1)
        ray_c = ray_d @ self.rotation.T  # direction in the colour frame
        origin_c = self.translation_m  # the depth sensor's centre, in the colour frame
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (distance_m - origin_c[2]) / ray_c[..., 2]  # ray parameter = depth-frame z
        return np.where(s > 0, s, np.inf).astype(np.float32)


def background_image(scene: TwinScene, k: IntrinsicsModel, seed: int) -> np.ndarray:
    """The static background seen by the colour camera (float32 RGB, 0..255): smooth random
    texture of feature size ``background_texture_px``, times a left-to-right light falloff."""
    h, w = k.height, k.width
    if scene.background_distance_m is None:
        return np.zeros((h, w, 3), np.float32)
    rng = np.random.default_rng([seed, 21])
    cell = max(1.0, scene.background_texture_px)
    gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    fine = rng.standard_normal((gh * 3, gw * 3)).astype(np.float32)
    tex = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    tex += 0.5 * cv2.resize(fine, (w, h), interpolation=cv2.INTER_CUBIC)
    tex /= max(float(tex.std()), 1e-6)
    shade = 1.0 + scene.background_texture * np.clip(tex, -2.5, 2.5) / 2.5
    ramp = 1.0 - scene.light_gradient * np.linspace(0.0, 1.0, w, dtype=np.float32)[None, :]
    # a faint tint variation so the texture is not grey-only
    tint = 1.0 + 0.06 * scene.background_texture * np.stack([tex, -tex, 0.5 * tex], -1) / 2.5
    rgb = np.asarray(scene.background_rgb, np.float32)[None, None, :]
    return np.clip(rgb * (shade * ramp)[..., None] * tint, 0, 255).astype(np.float32)


def shadow_width_px(cam: TwinCamera, fx_px: float, z_cloth_m: float, z_bg_m: float) -> int:
    """Width of the IR shadow band next to a surface at ``z_cloth_m`` before one at ``z_bg_m``."""
    if not (cam.ir_shadow and cam.ir_baseline_m > 0 and np.isfinite(z_bg_m)):
        return 0
    return int(round(cam.ir_baseline_m * fx_px * max(0.0, 1.0 / z_cloth_m - 1.0 / z_bg_m)))


def depth_artefacts(
    z_m: np.ndarray,
    cloth: np.ndarray,
    cloth_z_m: np.ndarray,
    background_z_m: np.ndarray,
    uniform: np.ndarray | None,
    cam: TwinCamera,
    fx_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth with flying pixels, IR-shadow holes) for one depth frame, or a window of one
    that holds the cloth and ``shadow_width_px`` to its left.

    ``z_m``: cloth over background (inf: nothing); ``cloth``: the cloth's pixels;
    ``cloth_z_m``: cloth depth (inf elsewhere); ``uniform``: U(0, 1) per pixel (None: no
    random artefacts, only the deterministic shadow).
    """
    shadow = np.zeros(cloth.shape, bool)
    has_bg = np.isfinite(background_z_m)
    if not cloth.any() or not has_bg.any():
        return z_m, shadow
    c8 = cloth.astype(np.uint8)
    if cam.ir_shadow and cam.ir_baseline_m > 0:
        z_fg = float(np.mean(cloth_z_m[cloth]))
        width = shadow_width_px(cam, fx_px, z_fg, float(np.mean(background_z_m[has_bg])))
        if width > 0:  # background within `width` px left of the cloth: x where cloth in (x, x+w]
            kernel = np.ones((1, width + 1), np.uint8)
            reach = cv2.dilate(c8, kernel, anchor=(0, 0)) > 0
            shadow = reach & ~cloth & has_bg
    if uniform is not None and cam.flying_pixel_probability > 0:
        ring = (cv2.dilate(c8, np.ones((3, 3), np.uint8)) > 0) & ~(
            cv2.erode(c8, np.ones((3, 3), np.uint8)) > 0
        )
        near_fg = cv2.erode(
            np.where(cloth, cloth_z_m, np.inf).astype(np.float32), np.ones((3, 3), np.uint8)
        )
        fly = ring & has_bg & np.isfinite(near_fg) & (uniform < cam.flying_pixel_probability)
        if fly.any():
            # a mix of the two surfaces' depths; the uniform draw below the probability
            # sets the mix (re-scaled to 0..1)
            mix = uniform[fly] / cam.flying_pixel_probability
            z_m = z_m.copy()
            z_m[fly] = near_fg[fly] + mix * (background_z_m[fly] - near_fg[fly])
    return z_m, shadow


class DepthSensor:
    """The depth sensor's frames: the cloth (triangles in the colour frame) rendered in the
    depth frame over the background plane, with stereo noise, holes, flying pixels and the
    IR shadow. The static background's noisy depth is pre-drawn a few times; each frame
    redraws only the window around the cloth and its shadow."""

    def __init__(self, sensors: SensorPair, cam: TwinCamera, scene: TwinScene, seed: int) -> None:
        self.sensors, self.cam = sensors, cam
        k = sensors.depth
        self.bank = NoiseBank(k.height, k.width, seed + 7)
        self.background_m = sensors.background_depth_m(scene.background_distance_m)
        finite = self.background_m[np.isfinite(self.background_m)]
        self.background_mean_m = float(finite.mean()) if finite.size else math.inf
        self.copies = [
            noisy_depth(
                self.background_m,
                self.bank,
                cam.depth_scale_m,
                cam.depth_sigma_per_m2,
                cam.hole_fraction,
                0.0,
            )  # fmt: skip
            for _ in range(BACKGROUND_COPIES)
        ]

    def __call__(self, tris_color: np.ndarray) -> np.ndarray:
        cam, bank, fx = self.cam, self.bank, self.sensors.depth.fx
        out = self.copies[int(bank.rng.integers(len(self.copies)))].copy()
        cloth_z, cloth_id = rasterize(self.sensors.to_depth_frame(tris_color), self.sensors.depth)
        cloth = cloth_id >= 0
        if not cloth.any():
            return out
        z_cloth = float(np.mean(cloth_z[cloth]))
        grow = shadow_width_px(cam, fx, z_cloth, self.background_mean_m) + 2
        rows, cols = bounding_box(cloth, grow=2)
        box = (rows, slice(max(cols.start - grow, 0), cols.stop))  # the shadow falls left
        c, cz, bg = cloth[box], cloth_z[box], self.background_m[box]
        z = np.where(c, cz, bg)
        z, shadow = depth_artefacts(z, c, cz, bg, bank.window(bank.uniform)[box], cam, fx)
        out[box] = noisy_depth(z, bank, cam.depth_scale_m, cam.depth_sigma_per_m2,
                               cam.hole_fraction, cam.edge_hole_probability, cloth=c,
                               extra_holes=shadow)  # fmt: skip
        return out
