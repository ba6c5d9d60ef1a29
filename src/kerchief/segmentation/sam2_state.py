"""The streaming pieces of the SAM-2 segmenter: a lazy frame source and the inference state.

``SAM2VideoPredictor.init_state`` only accepts a JPEG folder or an mp4 and holds every
frame; :func:`new_inference_state` builds the same dict around :class:`LazyFrames`, which
holds the current frame (and the one before, for a re-prompt) only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# ImageNet statistics, as sam2.utils.misc.load_video_frames normalises frames
_IMG_MEAN = (0.485, 0.456, 0.406)
_IMG_STD = (0.229, 0.224, 0.225)


class LazyFrames:
    """Indexable stand-in for ``init_state``'s image tensor: holds only the frames fed to it
    (the current one, and the one before for a re-prompt).

    ``resize="pil"`` preprocesses exactly as ``sam2.utils.misc`` preprocesses a JPEG (PIL
    resize to image_size^2, /255, ImageNet normalisation), on the CPU; ``"device"`` does
    the same on the model's device with torch's bicubic interpolation (on a GPU this
    takes the ~10 ms per 1024 px frame of PIL off the CPU; results differ from PIL's
    filter by interpolation rounding only)."""

    def __init__(
        self, image_size: int, num_frames: int, device: Any, hold: int = 2, resize: str = "pil"
    ) -> None:
        import torch

        if resize not in ("pil", "device"):
            raise ValueError(f"resize must be 'pil' or 'device', got {resize!r}")
        self._torch = torch
        self.image_size = image_size
        self.num_frames = num_frames
        self.device = device
        self.hold = hold
        self.resize = resize
        self._images: dict[int, Any] = {}
        where = device if resize == "device" else "cpu"
        self._mean = torch.tensor(_IMG_MEAN, dtype=torch.float32, device=where)[:, None, None]
        self._std = torch.tensor(_IMG_STD, dtype=torch.float32, device=where)[:, None, None]

    def feed(self, index: int, color_rgb: np.ndarray) -> None:
        torch = self._torch
        if self.resize == "device":
            x = torch.from_numpy(np.ascontiguousarray(color_rgb)).to(self.device)
            x = x.permute(2, 0, 1)[None].float() / 255.0
            size = (self.image_size, self.image_size)
            x = torch.nn.functional.interpolate(x, size=size, mode="bicubic", align_corners=False)
            img = ((x[0].clamp(0, 1) - self._mean) / self._std).contiguous()
        else:
            from PIL import Image

            resized = Image.fromarray(color_rgb).resize((self.image_size, self.image_size))
            img = torch.from_numpy(np.asarray(resized) / 255.0).permute(2, 0, 1).float()
            img -= self._mean
            img /= self._std
            img = img.to(self.device)
        self._images[index] = img
        for old in [k for k in self._images if k <= index - self.hold]:
            del self._images[old]

    def __getitem__(self, index: int) -> Any:
        try:
            return self._images[index]
        except KeyError:
            raise IndexError(f"frame {index} is no longer held by the lazy frame source") from None

    def __len__(self) -> int:
        return self.num_frames


def new_inference_state(predictor: Any, images: LazyFrames, height: int, width: int) -> dict:
    """The dict ``SAM2VideoPredictor.init_state`` builds, around a lazy frame source."""
    from collections import OrderedDict

    device = predictor.device
    return {
        "images": images,
        "num_frames": len(images),
        "offload_video_to_cpu": False,
        "offload_state_to_cpu": False,
        "video_height": height,
        "video_width": width,
        "device": device,
        "storage_device": device,
        "point_inputs_per_obj": {},
        "mask_inputs_per_obj": {},
        "cached_features": {},
        "constants": {},
        "obj_id_to_idx": OrderedDict(),
        "obj_idx_to_id": OrderedDict(),
        "obj_ids": [],
        "output_dict_per_obj": {},
        "temp_output_dict_per_obj": {},
        "frames_tracked_per_obj": {},
    }


def state_tensor_bytes(state: dict) -> int:
    """Bytes of all tensors reachable from an inference state (each storage once); the
    lazy frame source's images are counted too. Used to show memory stays flat."""
    seen: set[int] = set()
    total = 0

    def walk(obj: Any) -> None:
        nonlocal total
        if hasattr(obj, "untyped_storage") and hasattr(obj, "element_size"):
            storage = obj.untyped_storage()
            if storage.data_ptr() not in seen:
                seen.add(storage.data_ptr())
                total += storage.nbytes()
        elif isinstance(obj, dict):
            for v in obj.values():
                walk(v)
        elif isinstance(obj, (list, tuple)):
            for v in obj:
                walk(v)
        elif isinstance(obj, LazyFrames):
            walk(obj._images)

    walk(state)
    return total
