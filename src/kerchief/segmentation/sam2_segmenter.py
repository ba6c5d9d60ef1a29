"""SAM-2 video segmenter, streaming: frames are fed one at a time and old memory is pruned.

The model is built by the ``sam2`` package's own ``build_sam2_video_predictor`` (Hydra
config + strict checkpoint loader). ``SAM2VideoPredictor.init_state`` only accepts a JPEG
folder or an mp4 and holds every frame, so kerchief builds the same inference state
around :class:`LazyFrames` (an indexable source that holds the current frame only) and
runs the body of ``propagate_in_video`` frame by frame. Outputs of non-conditioning
frames older than ``keep_frames`` (16: the model looks back at most 6 frames for mask
memories and 15 for object pointers) are dropped, so memory stays flat over any session
length while the masks stay identical to the JPEG-folder path.

The first frame is prompted with the user's points/box, or else automatically from the
classical segmenter's mask: its bounding box and up to ``prompt_points`` points deepest
inside it (``auto_prompt="box_points"``, the default), or the mask itself (``"mask"``,
passed through as the frame's output). When the track is lost (the mask area collapses,
or it disagrees with the classical mask) the frame is re-prompted the same way from the
classical mask of that frame; see :class:`RepromptPolicy`.

On CUDA (defaults, each can be switched off): bf16 autocast, TF32 matmuls on GPUs that
have them, frames resized on the GPU, and sam2's own ``vos_optimized`` predictor
(``SAM2VideoPredictorVOS``: ``torch.compile`` of the image encoder, memory attention,
memory encoder, prompt encoder and mask decoder; minutes to compile the first time).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kerchief.errors import ConfigError, MissingDependencyError
from kerchief.segmentation.base import Prompt, Segmentation, Segmenter, check_frame
from kerchief.segmentation.classical import ClassicalConfig, ClassicalTracker
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.sam2_state import LazyFrames, new_inference_state, state_tensor_bytes
from kerchief.types import Frame

DEFAULT_CONFIG = "configs/sam2.1/sam2.1_hiera_t.yaml"
WEIGHTS_HINT = (
    "SAM-2 weights come from the facebookresearch/sam2 release checkpoints "
    "(e.g. sam2.1_hiera_tiny.pt for configs/sam2.1/sam2.1_hiera_t.yaml, listed in the "
    "sam2 repository's checkpoints/download_ckpts.sh); pass the file with --sam2-checkpoint PATH"
)
_OBJ_ID = 1
AUTO_PROMPTS = ("box_points", "mask")
__all__ = ["LazyFrames", "RepromptPolicy", "Sam2Config", "Sam2Segmenter", "state_tensor_bytes"]


@dataclass(frozen=True)
class RepromptPolicy:
    """When to re-prompt SAM-2 with the classical mask ("track lost").

    ``area_collapse_fraction``: lost when the mask has fewer pixels than this fraction of
    the median of recent accepted areas (None: off). ``min_iou_with_classical``: lost when
    IoU with the classical mask is below this (None: off). ``min_gap_frames``: at least
    this many frames between re-prompts.
    """

    enabled: bool = True
    area_collapse_fraction: float | None = 0.3
    min_iou_with_classical: float | None = None
    min_gap_frames: int = 10
    history_frames: int = 30

    def needs_classical(self) -> bool:
        return self.enabled and (
            self.area_collapse_fraction is not None or self.min_iou_with_classical is not None
        )


@dataclass(frozen=True)
class Sam2Config:
    checkpoint: str | os.PathLike | None
    config_name: str = DEFAULT_CONFIG
    device: str = "auto"  # "auto": cuda when available, else cpu
    image_size: int | None = None  # None: the config's own (1024 for the released models)
    keep_frames: int = 16  # non-conditioning outputs kept behind the current frame
    max_cond_frames: int = 4  # the first prompt plus the latest re-prompts
    num_frames: int | None = None  # session length if known (the model uses it, see docs)
    reprompt: RepromptPolicy = field(default_factory=RepromptPolicy)
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    auto_prompt: str = "box_points"  # from the classical mask: "box_points" or "mask"
    prompt_points: int = 3  # positive points of a box_points prompt
    # CUDA path; None: on when the device is CUDA, off otherwise
    vos_optimized: bool | None = None  # sam2's torch.compile'd SAM2VideoPredictorVOS
    bf16: bool | None = None  # autocast to bfloat16 (and TF32 matmuls)
    resize_on_device: bool | None = None  # frames resized by torch on the device, not PIL

    def __post_init__(self) -> None:
        if self.image_size is not None and (self.image_size < 64 or self.image_size % 32):
            raise ConfigError(
                f"SAM-2 image size must be a multiple of 32, >= 64, got {self.image_size}"
            )
        if self.keep_frames < 16:
            raise ConfigError(
                "keep_frames must be >= 16 (SAM-2 reads object pointers up to 15 frames back)"
            )
        if self.max_cond_frames < 1:
            raise ConfigError(f"max_cond_frames must be >= 1, got {self.max_cond_frames}")
        if self.auto_prompt not in AUTO_PROMPTS:
            raise ConfigError(
                f"auto_prompt must be one of {AUTO_PROMPTS}, got {self.auto_prompt!r}"
            )
        if self.prompt_points < 1:
            raise ConfigError(f"prompt_points must be >= 1, got {self.prompt_points}")

    def on_cuda(self, flag: bool | None, device: str) -> bool:
        """A CUDA-path switch resolved for ``device`` (None: on exactly on CUDA)."""
        cuda = device.startswith("cuda")
        if flag and not cuda:
            raise ConfigError(
                f"the SAM-2 CUDA path (vos_optimized, bf16) needs a CUDA device, not {device}"
            )
        return cuda if flag is None else flag


def _import_sam2() -> tuple[Any, Any]:
    try:
        import torch
    except ImportError as exc:
        raise MissingDependencyError("torch", "sam2", "SAM-2 segmentation") from exc
    try:
        from sam2.build_sam import build_sam2_video_predictor
    except ImportError as exc:
        raise MissingDependencyError("sam2", "sam2", "SAM-2 segmentation") from exc
    return torch, build_sam2_video_predictor


def resolve_device(device: str) -> str:
    """ "auto" -> "cuda" when a GPU is visible, else "cpu"; anything else is checked."""
    torch, _ = _import_sam2()
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} asked for, but torch sees no CUDA GPU")
    if not (device == "cpu" or device.startswith("cuda") or device == "mps"):
        raise ConfigError(f"device must be auto, cpu, cuda[:N] or mps, got {device!r}")
    return device


def build_predictor(cfg: Sam2Config, device: str) -> Any:
    """The sam2 video predictor from ``cfg`` via sam2's own builder and checkpoint loader."""
    torch, build_sam2_video_predictor = _import_sam2()
    if cfg.checkpoint is None:
        raise ConfigError(f"SAM-2 needs a checkpoint. {WEIGHTS_HINT}")
    ckpt = Path(cfg.checkpoint)
    if not ckpt.is_file():
        raise ConfigError(f"SAM-2 checkpoint {ckpt} does not exist. {WEIGHTS_HINT}")
    overrides = [] if cfg.image_size is None else [f"++model.image_size={cfg.image_size}"]
    if cfg.on_cuda(cfg.bf16, device):
        torch.backends.cuda.matmul.allow_tf32 = True  # as sam2's own benchmark.py
        torch.backends.cudnn.allow_tf32 = True
    try:
        predictor = build_sam2_video_predictor(
            cfg.config_name,
            str(ckpt),
            device=device,
            hydra_overrides_extra=overrides,
            vos_optimized=cfg.on_cuda(cfg.vos_optimized, device),
        )
    except Exception as exc:  # hydra, torch.load and load_state_dict all raise their own
        name = type(exc).__name__
        if "MissingConfig" in name or "ConfigCompositionException" in name:
            raise ConfigError(
                f"SAM-2 config {cfg.config_name!r} not found in the sam2 package "
                f"(e.g. {DEFAULT_CONFIG}): {exc}"
            ) from exc
        raise ConfigError(
            f"SAM-2 checkpoint {ckpt} could not be loaded for config {cfg.config_name!r} "
            f"({name}: {str(exc)[:200] or 'keys do not match the model'}). {WEIGHTS_HINT}"
        ) from exc
    try:
        import sam2._C  # noqa: F401  (the optional CUDA extension for hole filling)
    except ImportError:
        # without the extension every frame would warn and skip; 0 switches it off
        predictor.fill_hole_area = 0
    return predictor


class Sam2Segmenter(Segmenter):
    """SAM-2 tracking of one object (the cloth) over a frame stream; see module docstring."""

    name = "sam2"

    def __init__(self, config: Sam2Config, seed: int = 0) -> None:
        self.config = config
        self.seed = seed
        self.device = resolve_device(config.device)
        self.predictor = build_predictor(config, self.device)
        self.torch, _ = _import_sam2()
        self.reprompted_frames: list[int] = []
        self.state: dict | None = None  # the live inference state (for inspection)
        self.bf16 = config.on_cuda(config.bf16, self.device)
        self.resize = "device" if config.on_cuda(config.resize_on_device, self.device) else "pil"

    def describe(self) -> dict[str, object]:
        cfg = asdict(self.config)
        cfg["checkpoint"] = str(self.config.checkpoint)
        for key in ("vos_optimized", "bf16", "resize_on_device"):  # as resolved, not None
            cfg[key] = self.config.on_cuda(cfg[key], self.device)
        return {"segmenter": self.name, "device": self.device, "seed": self.seed, **cfg}

    def segment(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[Segmentation]:
        current: list[Frame] = []  # segment_logits yields right after reading each frame

        def tap() -> Iterator[Frame]:
            for frame in frames:
                current[:] = [frame]
                yield frame

        for idx, logits in self.segment_logits(tap(), prompt):
            frame = current[0]
            mask = logits > 0
            # confidence: mean probability SAM-2 gives the pixels it calls cloth
            confidence = 0.0
            if mask.any():
                confidence = float(np.mean(1.0 / (1.0 + np.exp(-logits[mask]))))
            reprompted = bool(self.reprompted_frames) and self.reprompted_frames[-1] == idx
            flags = (["reprompt"] if reprompted else []) + ([] if mask.any() else ["empty"])
            yield Segmentation(frame, mask, confidence, ";".join(flags))

    # -- the streaming loop --------------------------------------------------------------
    def segment_logits(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (position in the stream, float32 mask logits at frame resolution)."""
        torch, cfg, p = self.torch, self.config, self.predictor
        policy = cfg.reprompt
        classical = ClassicalTracker(cfg.classical, self.seed)
        self.reprompted_frames = []
        state = None
        images = None
        areas: list[int] = []
        last_prompt = 0
        for idx, frame in enumerate(frames):
            h, w = check_frame(frame)
            if state is None:
                if prompt is not None:
                    prompt.check_inside(w, h)
                images = LazyFrames(
                    p.image_size, cfg.num_frames or sys.maxsize, p.device, resize=self.resize
                )
                state = self.state = new_inference_state(p, images, h, w)
            elif (h, w) != (state["video_height"], state["video_width"]):
                raise ConfigError(f"frame {frame.index}: size {w}x{h} changed mid-stream")
            images.feed(idx, frame.color)
            need_classical = idx == 0 or policy.needs_classical()
            classical_mask = (
                classical.step(frame, prompt if idx == 0 else None) if need_classical else None
            )
            autocast = (
                torch.autocast("cuda", dtype=torch.bfloat16)
                if self.bf16
                else contextlib.nullcontext()
            )
            with torch.inference_mode(), autocast:
                if idx == 0:
                    logits = self._prompt(state, 0, prompt, classical_mask)
                else:
                    logits = self._track(state, idx)
                mask = logits > 0
                if idx > 0 and self._lost(mask, classical_mask, areas, idx - last_prompt):
                    assert classical_mask is not None
                    logits = self._reprompt(state, idx, classical_mask)
                    mask = logits > 0
                    self.reprompted_frames.append(idx)
                    last_prompt = idx
                    areas.clear()
                self._prune(state, idx)
                out = logits.float().cpu().numpy()
            areas.append(int(mask.sum()))
            del areas[: -policy.history_frames]
            yield idx, out

    def _prompt(self, state: dict, idx: int, prompt: Prompt | None, classical_mask) -> Any:
        p = self.predictor
        if prompt is None and self.config.auto_prompt == "box_points":
            prompt = Prompt.from_mask(classical_mask, self.config.prompt_points)
        if prompt is not None:
            points = (
                np.asarray(prompt.points_xy, np.float32).reshape(-1, 2)
                if prompt.points_xy
                else None
            )
            labels = np.asarray(prompt.point_labels, np.int32) if prompt.points_xy else None
            p.add_new_points_or_box(
                state, idx, _OBJ_ID, points=points, labels=labels, box=prompt.box_xyxy
            )
        elif classical_mask is not None and classical_mask.any():
            p.add_new_mask(state, idx, _OBJ_ID, classical_mask)
        else:  # nothing to prompt with: an empty mask prompt (the model tracks nothing)
            h, w = state["video_height"], state["video_width"]
            p.add_new_mask(state, idx, _OBJ_ID, np.zeros((h, w), bool))
        p.propagate_in_video_preflight(state)
        out = state["output_dict_per_obj"][0]["cond_frame_outputs"][idx]
        state["frames_tracked_per_obj"][0][idx] = {"reverse": False}
        return self._video_res(state, out["pred_masks"])

    def _track(self, state: dict, idx: int) -> Any:
        p = self.predictor
        obj_output_dict = state["output_dict_per_obj"][0]
        current_out, pred_masks = p._run_single_frame_inference(
            inference_state=state,
            output_dict=obj_output_dict,
            frame_idx=idx,
            batch_size=1,
            is_init_cond_frame=False,
            point_inputs=None,
            mask_inputs=None,
            reverse=False,
            run_mem_encoder=True,
        )
        obj_output_dict["non_cond_frame_outputs"][idx] = current_out
        state["frames_tracked_per_obj"][0][idx] = {"reverse": False}
        return self._video_res(state, pred_masks)

    def _video_res(self, state: dict, pred_masks: Any) -> Any:
        _, video_res = self.predictor._get_orig_video_res_output(
            state, pred_masks.to(state["device"])
        )
        return video_res[0, 0]

    def _lost(self, mask: np.ndarray, classical_mask, areas: list[int], since_prompt: int) -> bool:
        policy = self.config.reprompt
        if not policy.needs_classical() or since_prompt < policy.min_gap_frames:
            return False
        if classical_mask is None or not classical_mask.any():
            return False  # nothing better to prompt with
        mask_np = mask.cpu().numpy() if hasattr(mask, "cpu") else mask
        area = np.count_nonzero(mask_np)
        collapse = policy.area_collapse_fraction
        if collapse is not None and areas and area < collapse * float(np.median(areas)):
            return True
        min_iou = policy.min_iou_with_classical
        return min_iou is not None and iou(mask_np, classical_mask) < min_iou

    def _reprompt(self, state: dict, idx: int, classical_mask: np.ndarray) -> Any:
        """Make frame ``idx`` a fresh conditioning frame prompted with the classical mask
        (its image features are still cached, so only the heads run again)."""
        state["output_dict_per_obj"][0]["non_cond_frame_outputs"].pop(idx, None)
        state["frames_tracked_per_obj"][0].pop(idx, None)
        return self._prompt(state, idx, None, classical_mask)

    def _prune(self, state: dict, idx: int) -> None:
        """Drop what the model can no longer read: non-conditioning outputs older than
        ``keep_frames``, and conditioning frames beyond the first and the latest few."""
        cfg = self.config
        out = state["output_dict_per_obj"][0]
        horizon = idx - cfg.keep_frames
        non_cond = out["non_cond_frame_outputs"]
        for k in [k for k in non_cond if k < horizon]:
            del non_cond[k]
        tracked = state["frames_tracked_per_obj"][0]
        cond = out["cond_frame_outputs"]
        for k in [k for k in tracked if k < horizon and k not in cond]:
            del tracked[k]
        if len(cond) > cfg.max_cond_frames:
            ordered = sorted(cond)
            for k in ordered[1 : len(ordered) - cfg.max_cond_frames + 1]:
                del cond[k]
                tracked.pop(k, None)
                state["point_inputs_per_obj"][0].pop(k, None)
                state["mask_inputs_per_obj"][0].pop(k, None)
