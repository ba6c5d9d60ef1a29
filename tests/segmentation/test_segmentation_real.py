"""The classical segmenter on real photographs of cloth against hand-drawn reference masks.

Frames from three public sources (tests/cloth_samples.py, tests/data/README.md; skipped
when the files are not there) and tests/data/cloth/<source>/polygons.json, the reference
outlines drawn by eye (independent of any segmenter).
The frames have no registered depth, so this is the colour-only initialisation: a flood
of the background from the frame border, then GrabCut. At most one prompt per source,
the same for all its frames.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloth_samples import SOURCES, reference
from kerchief.segmentation import ClassicalSegmenter, parse_box
from kerchief.types import Frame

# the one prompt a source gets: the aRTF frames show a table (or bed) that fills most of
# the picture, so the border is not the cloth's background; one box holds all four cloths
PROMPTS = {"artf": "140,25,425,240"}


def iou(mask: np.ndarray, truth: np.ndarray, care: np.ndarray) -> float:
    union = np.count_nonzero((mask | truth) & care)
    return np.count_nonzero(mask & truth & care) / union


def first_masks(source: str) -> list[tuple[str, float, float]]:
    """(name, IoU, confidence) of the first-frame mask of every frame of a source."""
    prompt = parse_box(PROMPTS[source]) if source in PROMPTS else None
    out = []
    for name, rgb, truth, care in reference(source):
        seg = ClassicalSegmenter()
        result = next(seg.segment([Frame(0, 0, rgb, None)], prompt))
        assert "init" in result.flags.split(";")
        out.append((name, iou(result.mask, truth, care), result.confidence))
    return out


def test_reference_masks_are_plausible():
    """The reference is a real outline: a sizeable part of each frame, not its border."""
    for source in SOURCES:
        frames = reference(source)
        assert len(frames) >= 2
        for _, rgb, truth, _ in frames:
            assert 0.05 < truth.mean() < 0.9
            assert rgb.shape[1] <= 640


@pytest.mark.parametrize("source", SOURCES)
def test_classical_default_reaches_iou_09_on_each_real_source(source):
    results = first_masks(source)
    ious = [v for _, v, _ in results]
    assert np.mean(ious) >= 0.9, results
    assert min(ious) >= 0.85, results
    # the colour model fitted to the first mask reproduces it on the same frame
    assert all(c > 0.5 for _, _, c in results), results


def test_a_prompt_box_on_the_wrong_place_finds_no_cloth_there():
    """The box really steers the search: boxing a bare corner of the floor gives a mask
    that misses the jeans."""
    name, rgb, truth, care = reference("clopema")[0]
    box = parse_box("0,0,60,60")
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)], box)).mask
    assert iou(mask, truth, care) < 0.05


def test_the_next_frames_track_with_the_colour_model():
    """Frames after the first are classified by the colour model alone (no GrabCut): on
    the same picture again it keeps the jeans and the towels."""
    for source, index in (("clopema", 0), ("folding", 0)):
        name, rgb, truth, care = reference(source)[index]
        seg = ClassicalSegmenter()
        results = list(seg.segment([Frame(i, i, rgb, None) for i in range(3)]))
        masks = [r.mask for r in results]
        assert results[-1].flags == ""
        assert all(iou(m, truth, care) > 0.9 for m in masks), name
