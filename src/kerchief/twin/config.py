"""Settings of the synthetic twin: camera optics and noise, clocks, CAN capture faults.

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


@dataclass(frozen=True)
class TwinCamera:
    width: int = 640
    height: int = 480
    fps: float = 30.0
    hfov_deg: float = 69.0
    distance_m: float = 0.8  # camera on the spin axis, below the fingertip plane
    depth_scale_m: float = 0.001
    depth_sigma_per_m2: float = 0.0035  # RealSense-like stereo noise, std = k Z^2
    hole_fraction: float = 0.01
    edge_hole_probability: float = 0.5
    color_noise_sigma: float = 4.0
    color_format: str = "jpg"

    def __post_init__(self) -> None:
        _check("width", self.width, 16, 4096)
        _check("height", self.height, 16, 4096)
        _check("fps", self.fps, 1, 240)
        _check("hfov_deg", self.hfov_deg, 10, 150)
        _check("distance_m", self.distance_m, 0.2, 10)
        _check("depth_scale_m", self.depth_scale_m, 1e-6, 0.1)
        _check("hole_fraction", self.hole_fraction, 0, 1)
        _check("edge_hole_probability", self.edge_hole_probability, 0, 1)
        if self.color_format not in ("jpg", "png"):
            raise ConfigError(f"twin setting color_format={self.color_format!r}: jpg or png")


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
