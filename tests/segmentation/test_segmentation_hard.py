"""The classical segmenter on hard cases: a box prompt as a hard constraint, soft-shaded
low-contrast cloth, a second object at the border, and colour-only tracking that must not
drift into cloth-coloured background.

The synthetic scenes (hard_scenes.py) carry their exact truth; the real frames are the
public photographs of tests/cloth_samples.py with their independently drawn outlines
(skipped when the files are absent).
"""

from __future__ import annotations

import numpy as np
import pytest

from cloth_samples import reference
from hard_scenes import BEIGE_RGB, NAVY_RGB, dress_on_a_figure, satin_dress, two_objects
from kerchief.segmentation import ClassicalSegmenter, parse_box
from kerchief.types import Frame
from masked_samples import care, photos

ARTF_BOX = "140,25,425,240"  # the one box the aRTF tiles get (test_segmentation_real.py)


def iou(mask: np.ndarray, truth: np.ndarray, care: np.ndarray | None = None) -> float:
    care = np.ones_like(truth) if care is None else care
    return np.count_nonzero(mask & truth & care) / np.count_nonzero((mask | truth) & care)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_box_prompt_keeps_a_soft_shaded_pale_dress_whole(seed):
    """The border flood used to walk into the skirt (steps under its tolerance) and
    GrabCut returned the bodice alone (IoU 0.17): the box is now the constraint, and
    the flood stops at edges."""
    rgb, truth, box = satin_dress(seed=seed)
    prompt = parse_box(box)
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)], prompt)).mask
    assert iou(mask, truth) >= 0.95
    x0, y0, x1, y1 = (int(v) for v in prompt.box_xyxy)
    outside = np.ones_like(mask)
    outside[y0:y1, x0:x1] = False
    assert not (mask & outside).any()  # nothing outside the box is cloth
    # without a prompt the edge-stopped border flood finds it too
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)])).mask
    assert iou(mask, truth) >= 0.95


@pytest.mark.parametrize("seed", [0, 1])
def test_a_box_around_a_dress_on_a_figure_leaves_out_the_arms_and_legs(seed):
    """Bare arms against the dress and legs out of its hem lie inside the box and touch
    the dress: the plain box start returned them with it (IoU 0.77); the skin-hinted
    start leaves them out."""
    rgb, truth, box = dress_on_a_figure(NAVY_RGB, seed=seed)
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)], parse_box(box))).mask
    assert iou(mask, truth) >= 0.95


@pytest.mark.parametrize("seed", [0, 1])
def test_a_skin_coloured_garment_is_not_taken_for_skin(seed):
    """A camel dress is skin-coloured to a pixel rule: the hint must not cut it away."""
    rgb, truth, box = dress_on_a_figure(BEIGE_RGB, seed=seed)
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)], parse_box(box))).mask
    assert np.count_nonzero(mask & truth) >= 0.97 * np.count_nonzero(truth)


def test_without_a_prompt_the_centred_object_wins_over_one_the_border_cuts():
    rgb, truth = two_objects()
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)])).mask
    assert iou(mask, truth) >= 0.95


@pytest.mark.parametrize("index", range(4))
def test_colour_only_tracking_of_a_repeated_real_frame_does_not_drift(index):
    """The same picture three times is the same cloth three times: the towel on the
    patterned bed and the T-shirt on the table fell to IoU 0.53 and 0.58 by the third
    frame when the mask grew into cloth-coloured background."""
    name, rgb, truth, care = reference("artf")[index]
    seg = ClassicalSegmenter()
    frames = [Frame(i, i, rgb, None) for i in range(4)]
    masks = [r.mask for r in seg.segment(frames, parse_box(ARTF_BOX))]
    scores = [iou(m, truth, care) for m in masks]
    assert min(scores) >= 0.9, (name, scores)


# today's figures per source (docs/segmentation.md) as floors: the set only gets better
AUTHOR_MASK_FLOORS = {  # source -> (mean, min) IoU with one box prompt
    "ccp": (0.845, 0.65),
    "cihp": (0.685, 0.52),
    "fashionpedia": (0.94, 0.91),
    "viton_pfafn": (0.99, 0.99),
    "jssegannot": (0.9, 0.9),
    # cloth without a person: the CloPeMa authors' landmark polygons cut straight from
    # landmark to landmark (0.896 / 0.925 of our own traced outline), which caps the IoU
    "clopema_annot": (0.9, 0.89),
    # the aRTF authors' polygons on the README's mosaic and FiftyOne grid (dots left out);
    # on the grid's 263x148 tiles a box around a pale or blue shirt kept the pale table
    # (0.907 / 0.633) until a mask filling the box in the table's colours was implausible;
    # the pale shirt with a blue print (r2c0) lost its body to a flood through breaks in
    # its faint outline (0.635) until the sealed flood (0.925); the rectangles drawn on
    # r2c2 and r4c3 keep a flood sealed everywhere from the table (0.895, 0.715)
    "artf_annot": (0.96, 0.89),
    "vitonhd": (0.99, 0.99),
}
# the same photos without a prompt (docs/segmentation.md), where a figure is worth a floor
NO_PROMPT_FLOORS = {
    "artf_annot": (0.79, 0.0),  # a table filling the tile is the salient object (0.000)
    "clopema_annot": (0.9, 0.89),
    "viton_pfafn": (0.99, 0.99),
    "vitonhd": (0.99, 0.99),
}


@pytest.mark.parametrize("source", sorted(AUTHOR_MASK_FLOORS))
def test_garments_against_their_authors_masks(source):
    """70 photos from eight public sources (street fashion, people, product shots, garments
    on a floor), one box prompt around the garment, scored against the datasets' own
    masks. Garments over garments, hair, bags and hands inside the box make people harder
    than cloth on a table (docs/segmentation.md)."""
    scores = {}
    for name, rgb, truth, box in photos(source):
        mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)], parse_box(box))).mask
        scores[name] = iou(mask, truth, care(source, name, truth.shape))
    mean_floor, min_floor = AUTHOR_MASK_FLOORS[source]
    assert np.mean(list(scores.values())) >= mean_floor, scores
    assert min(scores.values()) >= min_floor, scores


@pytest.mark.parametrize("source", sorted(NO_PROMPT_FLOORS))
def test_cloth_without_a_person_against_its_authors_masks_without_a_prompt(source):
    """Garments lying on a floor and a product photo: the centred cloth is the salient
    object, so no prompt is needed (people are not: the person wins, not one garment)."""
    scores = {}
    for name, rgb, truth, _ in photos(source):
        mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)])).mask
        scores[name] = iou(mask, truth, care(source, name, truth.shape))
    mean_floor, min_floor = NO_PROMPT_FLOORS[source]
    assert np.mean(list(scores.values())) >= mean_floor, scores
    assert min(scores.values()) >= min_floor, scores


def test_an_edge_rich_background_does_not_trap_the_edge_stopped_flood():
    """The sunlit table's spots are edges too: the flood stopped at them would leave the
    table as cloth; the unstopped start is taken when it follows a far stronger edge."""
    name, rgb, truth, care = reference("artf")[2]  # navy shorts on a sunlit table
    mask = next(ClassicalSegmenter().segment([Frame(0, 0, rgb, None)])).mask
    assert iou(mask, truth, care) >= 0.95, name


@pytest.mark.parametrize("gap_px", [1, 2])
def test_the_sealed_flood_does_not_slip_through_a_break_in_an_outline(gap_px):
    """An outline (edge strength above the stop) with a break of one or two pixels: the
    plain flood from the box edge runs through the break and takes the whole cloth for
    background; the sealed flood closes the break and leaves the cloth inside (the pale
    shirt on a pale table, aRTF grid r2c0, failed this way)."""
    from dataclasses import replace

    from kerchief.segmentation.init import InitParams
    from kerchief.segmentation.starts import crop, flood_labels

    params = InitParams()
    c = crop(np.full((100, 100, 3), 128, np.uint8), (10, 10, 90, 90), params)
    ox, oy = c.origin
    edges = np.zeros(c.edges.shape, np.float32)
    x0, y0, x1, y1 = 30 - ox, 30 - oy, 70 - ox, 70 - oy  # a square cloth's outline, 2 px
    edges[y0 : y1 + 1, x0 : x1 + 1] = 50.0
    edges[y0 + 2 : y1 - 1, x0 + 2 : x1 - 1] = 0.0
    mid = (x0 + x1) // 2
    edges[y0 : y0 + 2, mid : mid + gap_px] = 0.0  # the break
    c = replace(c, edges=edges)
    square = np.zeros(edges.shape, bool)
    square[y0 : y1 + 1, x0 : x1 + 1] = True
    cloth = np.zeros(edges.shape, bool)
    cloth[y0 + 2 : y1 - 1, x0 + 2 : x1 - 1] = True
    seeds = ~c.inside
    plain = flood_labels(c, params, seeds) == 3  # cv2.GC_PR_FGD
    sealed = flood_labels(c, params, seeds, seal_px=params.seal_px) == 3
    assert not (plain & cloth).any()  # the plain flood ran through the break
    assert (sealed & cloth).sum() == cloth.sum()  # the sealed one left the cloth whole
    assert not (sealed & ~square).any()  # ... and flooded the rest
