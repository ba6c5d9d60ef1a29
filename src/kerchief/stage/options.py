"""How frames are measured: one set of options for process, batch, segment, replay and live."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from kerchief.errors import ConfigError
from kerchief.metrics.series import T90_MIN_HOLD_S
from kerchief.segmentation import (
    ClassicalConfig,
    ClassicalSegmenter,
    Prompt,
    Segmenter,
    parse_box,
    parse_point,
)

SEGMENTERS = ("classical", "sam2")
AREA_FORMS = ("median", "per_pixel")
MAX_SEED = 2**31 - 1


@dataclass(frozen=True)
class ProcessOptions:
    """How a session's frames are segmented and measured; part of the resumability hash.

    ``area_form`` picks the area that feeds the unfolding ratio: ``per_pixel`` by default,
    because the paper's median form is biased on a cloth that is not flat and square to the
    camera (docs/pipeline.md). ``prompt_*``: first-frame prompt for the segmenter
    (pixels of the colour image). ``register_depth``: map depth into the colour camera
    before segmenting and measuring, when the session's depth is not registered already
    (turning it off exists to show what registration is worth).
    """

    segmenter: str = "classical"
    sam2_checkpoint: str | None = None
    sam2_config: str | None = None
    sam2_image_size: int | None = None
    sam2_device: str = "auto"  # where SAM-2 runs; does not change the masks (not hashed)
    prompt_box: str | None = None
    prompt_points: tuple[str, ...] = ()
    prompt_bg_points: tuple[str, ...] = ()
    area_form: str = "per_pixel"
    register_depth: bool = True
    simulate: bool = True
    seed: int = 0
    # the model the sim runs: a `kerchief sim fit` fit.json (path or object), kept as its
    # values (and source) so the resumability hash follows the model itself
    sim_params: Any = None
    # t90 counts only once 90 % has then held this long (else "not reached", censored)
    t90_min_hold_s: float = T90_MIN_HOLD_S
    # how long after a frame's exposure the CAN samples that bracket it may come (live
    # waits this long for them; process treats a later one as never come, so both agree)
    wrist_wait_ms: float = 150.0

    def __post_init__(self) -> None:
        if self.segmenter not in SEGMENTERS:
            raise ConfigError(
                f"unknown segmenter {self.segmenter!r}; choose one of {', '.join(SEGMENTERS)}"
            )
        if self.area_form not in AREA_FORMS:
            raise ConfigError(f"area form must be 'median' or 'per_pixel', got {self.area_form!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed <= MAX_SEED):
            raise ConfigError(f"--seed must be an integer in 0..{MAX_SEED}, got {self.seed}")
        hold = self.t90_min_hold_s
        if not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold >= 0):
            raise ConfigError(f"--t90-min-hold-s must be >= 0 seconds, got {hold!r}")
        object.__setattr__(self, "t90_min_hold_s", float(hold))
        if self.sam2_image_size is not None and not (64 <= self.sam2_image_size <= 4096):
            raise ConfigError(
                f"--sam2-image-size must be between 64 and 4096, got {self.sam2_image_size}"
            )
        if not (0 <= self.wrist_wait_ms <= 10_000):
            raise ConfigError(f"--wrist-wait-ms must be 0..10000 ms, got {self.wrist_wait_ms}")
        # tuples, so the options hash and compare the same however they were given
        object.__setattr__(self, "prompt_points", tuple(self.prompt_points or ()))
        object.__setattr__(self, "prompt_bg_points", tuple(self.prompt_bg_points or ()))
        self.prompt()  # a malformed prompt fails here, before any frame is read
        if self.sim_params is not None:
            from kerchief.stage.sim_model import sim_model

            object.__setattr__(self, "sim_params", sim_model(self.sim_params))

    def prompt(self) -> Prompt | None:
        """The first-frame prompt these options describe (None without one)."""
        box = parse_box(self.prompt_box).box_xyxy if self.prompt_box else None
        points = [parse_point(p) for p in self.prompt_points]
        points += [parse_point(p, "--prompt-bg-point") for p in self.prompt_bg_points]
        labels = [1] * len(self.prompt_points) + [0] * len(self.prompt_bg_points)
        if box is None and not points:
            return None
        return Prompt(points_xy=tuple(points), point_labels=tuple(labels), box_xyxy=box)

    def to_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out["prompt_points"] = list(self.prompt_points)
        out["prompt_bg_points"] = list(self.prompt_bg_points)
        return out


def make_segmenter(
    options: ProcessOptions,
    num_frames: int | None = None,
    depth_scale_m: float = 0.001,
    device: str | None = None,
) -> Segmenter:
    """The segmenter ``options`` name; ``device`` (SAM-2 only; default ``options.sam2_device``)
    does not change its output."""
    if options.segmenter == "classical":
        return ClassicalSegmenter(ClassicalConfig(depth_scale=depth_scale_m), seed=options.seed)
    from kerchief.segmentation.sam2_segmenter import Sam2Config, Sam2Segmenter

    kwargs: dict[str, Any] = {
        "checkpoint": options.sam2_checkpoint,
        "num_frames": num_frames,
        "classical": ClassicalConfig(depth_scale=depth_scale_m),  # its first-frame prompt
        "device": device or options.sam2_device,
    }
    if options.sam2_config:
        kwargs["config_name"] = options.sam2_config
    if options.sam2_image_size:
        kwargs["image_size"] = options.sam2_image_size
    return Sam2Segmenter(Sam2Config(**kwargs))


def with_rig_defaults(options: ProcessOptions, session_dir: Any) -> ProcessOptions:
    """``options`` with the session's rig segmentation defaults (segmenter, prompts) filled
    in where the options leave them at kerchief's defaults: a flag that was given wins."""
    from kerchief.capture.rig import Rig

    rig = Rig.of_session(session_dir)
    if rig is None:
        return options
    seg, base = rig.segmentation, ProcessOptions()
    update: dict[str, Any] = {}
    if options.segmenter == base.segmenter and seg.segmenter != base.segmenter:
        update["segmenter"] = seg.segmenter
    if not (options.prompt_box or options.prompt_points or options.prompt_bg_points):
        update["prompt_box"] = seg.prompt_box or None
        update["prompt_points"] = tuple(seg.prompt_points)
        update["prompt_bg_points"] = tuple(seg.prompt_bg_points)
    return replace(options, **update) if update else options
