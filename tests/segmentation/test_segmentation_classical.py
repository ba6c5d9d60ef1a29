"""Classical segmenter against known masks of a rendered red octagonal star."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kerchief.errors import ConfigError
from kerchief.segmentation import ClassicalSegmenter, Prompt, parse_box
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.synthetic import StarScene, star_polygon
from kerchief.types import Frame


def run(scene: StarScene, n: int, prompt=None, seed=0):
    pairs = list(scene.frames(n, seed=seed))
    masks = [r.mask for r in ClassicalSegmenter().segment((f for f, _ in pairs), prompt)]
    return [iou(m, t) for m, (_, t) in zip(masks, pairs, strict=True)], masks, pairs


def test_auto_prompt_tracks_the_star_over_a_sequence():
    ious, masks, pairs = run(StarScene(), 60)
    assert min(ious) > 0.98
    assert all(m.dtype == bool and m.shape == (480, 640) for m in masks)


def test_noisier_scene_with_many_holes_and_darker_shading():
    scene = StarScene(colour_noise=22.0, hole_fraction=0.25, depth_noise_per_m2=0.01, depth_m=1.6)
    ious, _, _ = run(scene, 30, seed=4)
    # the scene darkens over time beyond what the first frames showed: adaptation follows
    assert np.mean(ious) > 0.98 and min(ious) > 0.93


def test_box_prompt_and_point_prompt_pick_the_cloth():
    scene = StarScene(tip_px=100)
    box = Prompt(box_xyxy=(170.0, 90.0, 470.0, 390.0))
    ious, _, _ = run(scene, 10, box)
    assert min(ious) > 0.98
    points = Prompt(points_xy=((320.0, 240.0), (40.0, 40.0)), point_labels=(1, 0))
    ious, _, _ = run(scene, 10, points)
    assert min(ious) > 0.98


def test_depth_band_cuts_a_red_object_touching_the_cloth_at_another_depth():
    scene = StarScene(distractor=False)
    pairs = list(scene.frames(12))
    frames = []
    for frame, truth in pairs:
        color, depth = frame.color.copy(), frame.depth.copy()
        # a red bar that touches the star on its right, 0.5 m nearer than the cloth
        cols = np.flatnonzero(truth.any(axis=0))
        x0 = int(cols.max()) - 5
        bar = np.zeros_like(truth)
        bar[200:280, x0 : x0 + 60] = True
        bar &= ~truth
        color[bar] = (185, 35, 40)
        depth[bar] = int(0.4 / scene.depth_scale)
        frames.append((dataclasses.replace(frame, color=color, depth=depth), truth, bar))
    masks = [r.mask for r in ClassicalSegmenter().segment(f for f, _, _ in frames)]
    for mask, (_, truth, bar) in list(zip(masks, frames, strict=True))[1:]:
        assert np.count_nonzero(mask & bar) < 0.05 * np.count_nonzero(bar)
        assert iou(mask, truth) > 0.97


def test_segment_is_lazy():
    scene = StarScene()
    pulled = []

    def source():
        for i in range(1000):
            pulled.append(i)
            yield scene.render(i)[0]

    it = ClassicalSegmenter().segment(source())
    next(it), next(it)
    assert pulled == [0, 1]


def test_star_polygon_is_two_overlapped_squares():
    from kerchief.metrics import shoelace_area

    poly = star_polygon(0, 0, 1.0, 0.0)
    side = np.sqrt(2.0)
    # area of two squares of side a at 45 deg minus their overlap (the regular octagon
    # inscribed in both, apothem a/2): 2 a^2 - 2 sqrt(2) (a/2)^2 (sqrt 2 - 1) * 2
    octagon = 8 * (side / 2) ** 2 * np.tan(np.pi / 8)
    assert shoelace_area(poly) == pytest.approx(2 * side**2 - octagon)


def test_empty_scene_gives_empty_masks_not_errors():
    blank = Frame(0, 0, np.full((120, 160, 3), 20, np.uint8), np.zeros((120, 160), np.uint16))
    masks = [
        r.mask for r in ClassicalSegmenter().segment([blank, dataclasses.replace(blank, index=1)])
    ]
    assert [m.any() for m in masks] == [False, False]


@pytest.mark.parametrize(
    "make,needle",
    [
        (lambda: parse_box("1,2,3"), "four numbers"),
        (lambda: parse_box("a,b,c,d"), "four numbers"),
        (lambda: parse_box("10,10,5,20"), "x0 < x1"),
        (lambda: Prompt(points_xy=((1.0, 2.0),), point_labels=()), "labels"),
        (lambda: Prompt(points_xy=((1.0, 2.0),), point_labels=(2,)), "0 or 1"),
        (lambda: Prompt(), "at least one"),
    ],
)
def test_bad_prompts_raise(make, needle):
    with pytest.raises(ConfigError, match=needle):
        make()


def test_prompt_outside_the_frame_is_refused():
    frame = StarScene().render(0)[0]
    with pytest.raises(ConfigError, match="outside"):
        list(ClassicalSegmenter().segment([frame], parse_box("700,500,900,600")))


def test_bad_frame_arrays_are_refused():
    bad = Frame(0, 0, np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint16))
    with pytest.raises(ConfigError, match=r"\(H, W, 3\)"):
        list(ClassicalSegmenter().segment([bad]))
