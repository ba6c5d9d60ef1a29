"""Tuning of the classical segmenter (:mod:`kerchief.segmentation.classical`), checked
when it is made."""

from __future__ import annotations

from dataclasses import dataclass, field

from kerchief.errors import ConfigError
from kerchief.segmentation.init import InitParams


@dataclass(frozen=True)
class ClassicalConfig:
    """Tuning of :class:`ClassicalSegmenter` (defaults suit a cloth seen from 0.3-3 m)."""

    learn_frames: int = 5  # colour statistics accumulate over this many first frames
    adapt_every: int = 10  # then follow slow lighting changes every N frames (0: never)
    adapt_keep: float = 0.7  # weight left to the old statistics at each adaptation
    depth_band_m: float = 0.3  # half width of the depth band around the cloth's median depth
    depth_scale: float = 0.001  # metres per unit of integer depth
    morph_px: int = 5  # opening/closing kernel diameter
    # behind the depth band, yet kept within this share of the cloth's reach of the band's
    # pixels: the leading edge that depth, exposed at another time, lags (depth_band.py)
    depth_lead_fraction: float = 0.06
    min_region_px: int = 64  # smaller regions are never the cloth
    # classify only a window around the last mask (its reach, as region keeping uses);
    # a mask touching the window's edge is redone on the whole frame
    roi: bool = True
    init: InitParams = field(default_factory=InitParams)
    area_jump: float = 3.0  # lost: area beyond this factor of the recent median, either way
    border_touch: float = 0.1  # lost: newly touching this fraction of the frame's edge
    reinit_gap_frames: int = 5  # at most one re-initialisation per this many frames
    area_history: int = 5  # good frames whose median area is the reference
    # colour-only drift: a mask beyond this factor of the reference area is held to what
    # continues the last good mask, and to at most drift_px beyond it
    drift_growth: float = 1.4
    drift_px: int = 12

    def __post_init__(self) -> None:
        if self.learn_frames < 1:
            raise ConfigError(f"learn_frames must be >= 1, got {self.learn_frames}")
        if not self.depth_band_m > 0 or not self.depth_scale > 0:
            raise ConfigError("depth_band_m and depth_scale must be positive")
        if self.adapt_every < 0 or not 0 < self.adapt_keep <= 1:
            raise ConfigError("adapt_every must be >= 0 and adapt_keep in (0, 1]")
        if not 0 <= self.depth_lead_fraction <= 0.5:
            raise ConfigError(
                f"depth_lead_fraction must be in [0, 0.5], got {self.depth_lead_fraction}"
            )
        if self.morph_px < 1:
            raise ConfigError(f"morph_px must be >= 1, got {self.morph_px}")
        if not self.area_jump > 1 or not 0 < self.border_touch <= 1:
            raise ConfigError("area_jump must be > 1 and border_touch in (0, 1]")
        if not self.drift_growth > 1 or self.drift_px < 0:
            raise ConfigError("drift_growth must be > 1 and drift_px >= 0")
        if self.reinit_gap_frames < 1 or self.area_history < 1:
            raise ConfigError("reinit_gap_frames and area_history must be >= 1")
