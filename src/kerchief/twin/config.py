"""Settings of the synthetic twin: a D435-like camera rig, the scene, clocks, CAN faults.

Camera rig (:class:`TwinCamera`): two sensors as on an Intel RealSense D435 at 640x480 —
colour fx ~612 (55 deg horizontal field), depth (the left IR imager) fx ~384 (80 deg) —
with the depth-to-colour extrinsics of a real unit (~15 mm baseline, a few tenths of a
degree of rotation); the depth sensor exposes ``depth_offset_ms`` before the colour one.
Figures from ``rs-enumerate-devices`` listings of D435 units in librealsense /
realsense-ros issues (docs/sessions.md, "The twin rig").

Clock model (all times integer ns). Frame k is exposed at host time
``t_k = t0 + k / fps``; the camera stamps it ``d_k = d0 + (t_k - t0) / (1 + drift)``
(its clock runs ``drift_ppm`` slow), and the host receives it at
``t_k + latency_min + delay_k`` with ``delay_k`` >= 0 (exponential, mean ``jitter_mean_ms``,
plus rare ``late_ms`` outliers), never before the previous frame. So the lower envelope
of arrivals is ``host = (t0 + latency_min) + (d - d0) * (1 + drift)``: its offset at d0,
``t0 + latency_min - d0``, is the clock offset written to ``truth/clock.json``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from kerchief.control.simulated_wrist import WristDynamics
from kerchief.errors import ConfigError

DEFAULT_START_HOST_NS = 1_750_000_000_000_000_000  # a fixed epoch keeps runs reproducible
DEFAULT_DEVICE_START_NS = 12_345_678_901  # camera uptime-like clock


def _check(name: str, value: float, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"twin setting {name}={value!r} is outside [{lo}, {hi}]")


D435_COLOR_HFOV_DEG = 2 * math.degrees(math.atan(320 / 612.4))  # fx 612.4 at 640 px
D435_DEPTH_HFOV_DEG = 2 * math.degrees(math.atan(320 / 384.2))  # fx 384.2 at 640 px


@dataclass(frozen=True)
class TwinCamera:
    """The camera rig. ``width``/``height``/``hfov_deg`` are the colour sensor's; the depth
    sensor has its own (``depth_width``/``depth_height`` None: the colour size)."""

    width: int = 640
    height: int = 480
    fps: float = 30.0
    hfov_deg: float = D435_COLOR_HFOV_DEG
    distance_m: float = 0.8  # colour camera on the spin axis, below the fingertip plane
    depth_width: int | None = None
    depth_height: int | None = None
    depth_hfov_deg: float = D435_DEPTH_HFOV_DEG
    # p_color = R p_depth + t (a D435: the colour imager ~15 mm from the left IR imager)
    depth_to_color_translation_m: tuple[float, float, float] = (0.0148, 0.0001, 0.0005)
    depth_to_color_rotation_deg: tuple[float, float, float] = (0.09, -0.36, 0.14)  # x, y, z
    depth_offset_ms: float = 2.0  # depth exposed this long before colour (no hardware sync)
    depth_scale_m: float = 0.001
    depth_sigma_per_m2: float = 0.0035  # RealSense-like stereo noise, std = k Z^2
    hole_fraction: float = 0.01
    edge_hole_probability: float = 0.5
    flying_pixel_probability: float = 0.5  # silhouette-edge depth mixes cloth and background
    ir_baseline_m: float = 0.050  # IR imager baseline: sets the shadow band's width
    ir_shadow: bool = True  # no depth where the projector/second imager cannot see (left side)
    color_noise_sigma: float = 4.0
    color_format: str = "jpg"

    def __post_init__(self) -> None:
        _check("width", self.width, 16, 4096)
        _check("height", self.height, 16, 4096)
        _check("fps", self.fps, 1, 240)
        _check("hfov_deg", self.hfov_deg, 10, 150)
        _check("distance_m", self.distance_m, 0.2, 10)
        for name in ("depth_width", "depth_height"):
            if getattr(self, name) is not None:
                _check(name, getattr(self, name), 16, 4096)
        _check("depth_hfov_deg", self.depth_hfov_deg, 10, 150)
        if (
            len(self.depth_to_color_translation_m) != 3
            or len(self.depth_to_color_rotation_deg) != 3
        ):
            raise ConfigError("twin depth_to_color translation and rotation take 3 values each")
        for v in self.depth_to_color_translation_m:
            _check("depth_to_color_translation_m", v, -0.5, 0.5)
        for v in self.depth_to_color_rotation_deg:
            _check("depth_to_color_rotation_deg", v, -10, 10)
        _check("depth_offset_ms", self.depth_offset_ms, 0, 1000 / self.fps)
        _check("depth_scale_m", self.depth_scale_m, 1e-6, 0.1)
        _check("depth_sigma_per_m2", self.depth_sigma_per_m2, 0, 0.1)
        _check("hole_fraction", self.hole_fraction, 0, 1)
        _check("edge_hole_probability", self.edge_hole_probability, 0, 1)
        _check("flying_pixel_probability", self.flying_pixel_probability, 0, 1)
        _check("ir_baseline_m", self.ir_baseline_m, 0, 0.5)
        _check("color_noise_sigma", self.color_noise_sigma, 0, 100)
        if self.color_format not in ("jpg", "png"):
            raise ConfigError(f"twin setting color_format={self.color_format!r}: jpg or png")

    @property
    def depth_size(self) -> tuple[int, int]:
        return (self.depth_width or self.width, self.depth_height or self.height)


@dataclass(frozen=True)
class TwinScene:
    """What the colour camera sees besides the cloth's outline.

    A textured background plane (a ceiling) ``background_distance_m`` from the camera (None:
    nothing there, black and no depth), brightness falling off linearly across the image by
    ``light_gradient``; the cloth lit by a directional light (``light_dir``, camera frame,
    pointing from the light) plus ``ambient``, from its particle geometry (smooth vertex
    normals, so folds show), optionally with a printed pattern of stripes.
    """

    background_distance_m: float | None = 2.2
    background_rgb: tuple[int, int, int] = (150, 140, 125)  # a beige, slightly warm ceiling
    background_texture: float = 0.25  # relative contrast of the texture (0: flat)
    background_texture_px: float = 12.0  # feature size of the texture in colour pixels
    light_gradient: float = 0.35  # brightness falls by this fraction from left to right
    fabric_rgb: tuple[int, int, int] = (200, 28, 36)
    light_dir: tuple[float, float, float] = (0.4, -0.3, 1.0)
    ambient: float = 0.3
    pattern: str = "none"  # "none" | "stripes"
    pattern_period_m: float = 0.04
    pattern_rgb: tuple[int, int, int] = (235, 225, 210)

    def __post_init__(self) -> None:
        if self.background_distance_m is not None:
            _check("background_distance_m", self.background_distance_m, 0.3, 20)
        for name in ("background_rgb", "fabric_rgb", "pattern_rgb"):
            rgb = getattr(self, name)
            if len(rgb) != 3:
                raise ConfigError(f"twin setting {name} takes 3 values")
            for v in rgb:
                _check(name, v, 0, 255)
        _check("background_texture", self.background_texture, 0, 1)
        _check("background_texture_px", self.background_texture_px, 1, 1000)
        _check("light_gradient", self.light_gradient, 0, 0.9)
        if len(self.light_dir) != 3 or not any(self.light_dir):
            raise ConfigError("twin setting light_dir takes 3 values, not all 0")
        _check("ambient", self.ambient, 0, 1)
        if self.pattern not in ("none", "stripes"):
            raise ConfigError(f"twin setting pattern={self.pattern!r}: none or stripes")
        _check("pattern_period_m", self.pattern_period_m, 0.005, 1)


@dataclass(frozen=True)
class TwinClock:
    device_start_ns: int = DEFAULT_DEVICE_START_NS
    drift_ppm: float = 40.0
    latency_min_ms: float = 8.0
    jitter_mean_ms: float = 0.3
    late_fraction: float = 0.01
    late_ms: float = 25.0
    frame_drop_probability: float = 0.01

    def __post_init__(self) -> None:
        _check("drift_ppm", self.drift_ppm, -1000, 1000)
        _check("latency_min_ms", self.latency_min_ms, 0, 1000)
        _check("jitter_mean_ms", self.jitter_mean_ms, 0, 1000)
        _check("late_fraction", self.late_fraction, 0, 0.5)
        _check("late_ms", self.late_ms, 0, 10000)
        _check("frame_drop_probability", self.frame_drop_probability, 0, 0.5)


@dataclass(frozen=True)
class TwinCan:
    latency_ms: float = 0.2
    jitter_ms: float = 0.05  # std of a half-normal extra delay
    drop_probability: float = 0.001

    def __post_init__(self) -> None:
        _check("latency_ms", self.latency_ms, 0, 1000)
        _check("jitter_ms", self.jitter_ms, 0, 1000)
        _check("drop_probability", self.drop_probability, 0, 0.5)


@dataclass(frozen=True)
class TwinConfig:
    camera: TwinCamera = field(default_factory=TwinCamera)
    scene: TwinScene = field(default_factory=TwinScene)
    clock: TwinClock = field(default_factory=TwinClock)
    can: TwinCan = field(default_factory=TwinCan)
    # the wrist as hardware: compliance, friction, backlash, limits, encoders, bus delay
    wrist: WristDynamics = field(default_factory=WristDynamics)
    start_host_ns: int | None = DEFAULT_START_HOST_NS  # None: the wall clock at start
    realtime: bool = False  # pace frames and CAN to the wall clock (live `record`)
    write_masks: bool = False  # truth/masks/NNNNNN.png, the noise-free cloth silhouette
    sim_backend: str = "numba"
    control_process: bool = False  # controller + wrist in a child process (same output)

    def to_dict(self) -> dict:
        return asdict(self)
