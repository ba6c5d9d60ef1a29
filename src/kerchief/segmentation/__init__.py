"""kerchief.segmentation: frame stream -> mask stream (classical default, SAM-2 optional).

SAM-2 lives in :mod:`kerchief.segmentation.sam2_segmenter` and is imported only when asked
for, so ``import kerchief.segmentation`` never needs torch.
"""

from kerchief.segmentation.base import (
    GivenMask,
    Prompt,
    Segmentation,
    Segmenter,
    parse_box,
    parse_point,
)
from kerchief.segmentation.classical import ClassicalConfig, ClassicalSegmenter, ClassicalTracker

__all__ = [
    "ClassicalConfig",
    "ClassicalSegmenter",
    "ClassicalTracker",
    "GivenMask",
    "Prompt",
    "Segmentation",
    "Segmenter",
    "parse_box",
    "parse_point",
]
