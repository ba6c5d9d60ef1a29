"""A session's masks as PNG files, and their comparison with reference masks.

``export_mask_pngs`` writes one PNG per frame, ``mask_<frame index, 6 digits>.png``,
0 = background, 255 = cloth. ``evaluate_masks`` reads reference PNGs from a folder: the
last run of digits in a file's name is the frame index it belongs to (``000012.png``,
``mask_12.png`` and ``frame0012_gt.png`` all mean frame 12), any nonzero pixel is cloth.
It reports the IoU of every frame that has both a mask and a reference, their mean and
minimum, and the frames below a threshold (0.9).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from kerchief.errors import ConfigError, DataError
from kerchief.fileio.atomic import atomic_write_bytes

_DIGITS = re.compile(r"(\d+)(?!.*\d)")
REFERENCE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def mask_png_name(index: int) -> str:
    return f"mask_{int(index):06d}.png"


def export_mask_pngs(
    masks: Iterable[tuple[int, int, np.ndarray]], out_dir: str | os.PathLike
) -> int:
    """Write (frame index, t_ns, mask) items as 0/255 PNGs into ``out_dir``; returns how many."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--export-masks {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for index, _, mask in masks:
        ok, png = cv2.imencode(".png", np.where(mask, 255, 0).astype(np.uint8))
        if not ok:
            raise DataError(f"frame {index}: mask could not be encoded as PNG")
        atomic_write_bytes(out / mask_png_name(index), png.tobytes())
        n += 1
    return n


def reference_masks(gt_dir: str | os.PathLike) -> dict[int, Path]:
    """Frame index -> reference mask file of a folder (module docstring)."""
    folder = Path(gt_dir)
    if not folder.is_dir():
        raise ConfigError(f"--eval {folder}: no such folder of reference masks")
    found: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in REFERENCE_SUFFIXES or not path.is_file():
            continue
        m = _DIGITS.search(path.stem)
        if m is None:
            continue
        index = int(m.group(1))
        if index in found:
            raise DataError(
                f"--eval {folder}: {found[index].name} and {path.name} are both frame {index}"
            )
        found[index] = path
    if not found:
        raise DataError(f"--eval {folder}: no image whose name holds a frame index")
    return found


def _read_reference(path: Path, shape: tuple[int, int]) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"reference mask {path} is not a readable image")
    if image.ndim == 3:
        image = image.max(axis=2)
    if image.shape != shape:
        raise DataError(
            f"reference mask {path.name} is {image.shape[1]}x{image.shape[0]}, "
            f"the frame is {shape[1]}x{shape[0]}"
        )
    return image != 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union (1.0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def evaluate_masks(
    masks: Iterable[tuple[int, int, np.ndarray]],
    gt_dir: str | os.PathLike,
    threshold: float = 0.9,
) -> dict:
    """IoU of each mask that has a reference in ``gt_dir`` (module docstring)."""
    refs = reference_masks(gt_dir)
    per_frame: dict[int, float] = {}
    for index, _, mask in masks:
        path = refs.get(int(index))
        if path is not None:
            per_frame[int(index)] = round(iou(mask, _read_reference(path, mask.shape)), 6)
    missing = sorted(set(refs) - set(per_frame))
    if not per_frame:
        raise DataError(
            f"--eval {gt_dir}: none of its {len(refs)} reference masks (frames "
            f"{_span(refs)}) matches a frame of the session"
        )
    values = np.array(list(per_frame.values()))
    return {
        "frames": len(per_frame),
        "mean_iou": float(values.mean()),
        "min_iou": float(values.min()),
        "threshold": threshold,
        "frames_below_threshold": [i for i, v in per_frame.items() if v < threshold],
        "iou_per_frame": {str(i): v for i, v in per_frame.items()},
        "references_without_frame": missing,
    }


def _span(indices: Iterable[int]) -> str:
    s = sorted(indices)
    return f"{s[0]}..{s[-1]}" if len(s) > 1 else str(s[0])
