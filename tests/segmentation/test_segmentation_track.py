"""Classical segmenter: prompts, colour-only input and track-loss re-initialisation, against
the known masks of the rendered star (kerchief.segmentation.synthetic)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kerchief.errors import ConfigError
from kerchief.segmentation import (
    ClassicalConfig,
    ClassicalSegmenter,
    Prompt,
    parse_box,
    parse_point,
)
from kerchief.segmentation.colour import ColourModel
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.synthetic import BACKGROUND_RGB, StarScene
from kerchief.segmentation.track import check_track, edge_touch
from kerchief.types import Frame

SCENE = StarScene(distractor=False)


def run(frames, prompt=None):
    """(masks, confidences, flags) of a frame sequence."""
    seg = ClassicalSegmenter()
    masks, conf, flags = [], [], []
    for result in seg.segment(frames, prompt):
        masks.append(result.mask)
        conf.append(result.confidence)
        flags.append(result.flags)
    return masks, conf, flags


# -- prompts ---------------------------------------------------------------------------
def test_parse_point_and_box():
    assert parse_point(" 12.5, 40 ") == (12.5, 40.0)
    assert parse_box("1,2,30,40").box_xyxy == (1.0, 2.0, 30.0, 40.0)
    for bad in ("1", "1,2,3", "a,b", "nan,3", "inf,1"):
        with pytest.raises(ConfigError, match="two numbers x,y"):
            parse_point(bad)
    with pytest.raises(ConfigError, match="--prompt-bg-point"):
        parse_point("x", "--prompt-bg-point")
    prompt = Prompt(points_xy=((1.0, 2.0), (3.0, 4.0)), point_labels=(1, 0))
    assert prompt.positive_points == [(1, 2)] and prompt.negative_points == [(3, 4)]


@pytest.mark.parametrize(
    "prompt",
    [
        parse_box("600,400,700,500"),  # partly outside
        parse_box("-5,10,100,100"),
        Prompt(points_xy=((640.0, 10.0),), point_labels=(1,)),  # x = width is outside
        Prompt(points_xy=((10.0, -1.0),), point_labels=(0,)),
    ],
)
def test_a_prompt_outside_the_frame_is_a_config_error_naming_the_frame(prompt):
    frame = SCENE.render(0)[0]
    with pytest.raises(ConfigError, match="640x480 frame"):
        list(ClassicalSegmenter().segment([frame], prompt))


def test_a_box_up_to_the_frame_edge_is_inside():
    frame, truth = SCENE.render(0)
    (mask,) = [r.mask for r in ClassicalSegmenter().segment([frame], parse_box("0,0,640,480"))]
    assert iou(mask, truth) > 0.98


def test_points_choose_between_two_cloths():
    """Two red stars side by side at the same depth: a positive point picks one, and a
    background point on the other keeps it out."""
    left = StarScene(distractor=False, tip_px=70).render(0)[0]
    h, w = left.color.shape[:2]
    color, depth = left.color.copy(), left.depth.copy()
    shift = 180
    color[:, :-shift] = left.color[:, shift:]  # the star moved to the left ...
    depth[:, :-shift] = left.depth[:, shift:]
    right = left.color[:, : w - shift]  # ... and a copy on the right
    color[:, shift:] = np.where(right != BACKGROUND_RGB, right, color[:, shift:])
    frame = dataclasses.replace(left, color=color, depth=None)
    pos, neg = (320.0 - shift, 240.0), (320.0, 240.0)
    only_left = Prompt(points_xy=(pos, neg), point_labels=(1, 0))
    (mask,) = [r.mask for r in ClassicalSegmenter().segment([frame], only_left)]
    xs = np.nonzero(mask)[1]
    assert mask[240, 320 - shift] and not mask[240, 320]
    assert xs.max() < 320 - 20


# -- colour only -----------------------------------------------------------------------
def test_colour_only_frames_segment_on_colour_alone():
    """No depth (None), or depth that is all zeros: the same masks, close to the truth."""
    pairs = list(SCENE.frames(12))
    none = [dataclasses.replace(f, depth=None) for f, _ in pairs]
    zeros = [dataclasses.replace(f, depth=np.zeros_like(f.depth)) for f, _ in pairs]
    masks_none, conf, flags = run(none)
    masks_zero, _, _ = run(zeros)
    assert flags[0] == "init"
    for a, b, (_, truth) in zip(masks_none, masks_zero, pairs, strict=True):
        assert np.array_equal(a, b)
        assert iou(a, truth) > 0.97
    assert min(conf) > 0.8


# -- track loss ------------------------------------------------------------------------
def blank_like(frame: Frame) -> Frame:
    color = np.empty_like(frame.color)
    color[:] = BACKGROUND_RGB
    depth = np.full_like(frame.depth, int(SCENE.background_depth_m / SCENE.depth_scale))
    return dataclasses.replace(frame, color=color, depth=depth)


def test_cloth_gone_then_back_is_found_again():
    """The cloth leaves the picture for 6 frames: empty masks with confidence 0 (a
    re-initialisation finds nothing and the last good state is kept), and the cloth is
    followed again as soon as it is back."""
    pairs = list(SCENE.frames(24))
    frames = [blank_like(f) if 8 <= f.index < 14 else f for f, _ in pairs]
    masks, conf, flags = run(frames)
    assert all("empty" in flags[i] and conf[i] == 0.0 for i in range(8, 14))
    assert "reinit_failed" in flags[8]
    assert all(not masks[i].any() for i in range(8, 14))
    assert all(iou(masks[i], pairs[i][1]) > 0.97 for i in range(14, 24))
    assert all(conf[i] > 0.8 for i in range(15, 24))


def test_a_sudden_light_change_re_initialises_from_depth():
    """From frame 10 the light drops to 35 %: the colour model learnt before sees no cloth,
    the tracker re-initialises (the depth still shows the cloth) and follows it."""
    pairs = list(SCENE.frames(20))
    frames = []
    for f, _ in pairs:
        if f.index >= 10:
            f = dataclasses.replace(f, color=(f.color.astype(np.float32) * 0.35).astype(np.uint8))
        frames.append(f)
    masks, conf, flags = run(frames)
    assert flags[10] == "reinit" and all(flags[i] == "" for i in range(11, 20))
    assert all(iou(masks[i], pairs[i][1]) > 0.97 for i in range(10, 20))
    # without re-initialisation the old colour model misses the darkened cloth
    config = ClassicalConfig(reinit_gap_frames=100)
    stale = [r.mask for r in ClassicalSegmenter(config).segment(frames)]
    assert iou(stale[10], pairs[10][1]) < 0.5


def test_an_area_jump_is_flagged_and_not_learnt():
    """For one frame a red board at the cloth's depth touches it: the mask jumps to more
    than 3x the area, re-initialisation cannot separate them either, so the frame is
    flagged with confidence 0 and the last good state kept: the next frame is the cloth
    again."""
    scene = StarScene(distractor=False, tip_px=80.0)
    pairs = list(scene.frames(14))
    frames = [f for f, _ in pairs]
    f = frames[8]
    color, depth = f.color.copy(), f.depth.copy()
    color[10:470, 395:630] = (185, 35, 40)
    depth[10:470, 395:630] = int(scene.depth_m / scene.depth_scale)
    frames[8] = dataclasses.replace(f, color=color, depth=depth)
    masks, conf, flags = run(frames)
    assert "area_jump" in flags[8] and "reinit_failed" in flags[8] and conf[8] == 0.0
    assert all(iou(masks[i], pairs[i][1]) > 0.97 for i in range(9, 14))
    assert all(flags[i] == "" for i in range(10, 14))


def test_check_track_flags_and_confidence():
    class Limits:
        min_region_px, area_jump, border_touch = 64, 3.0, 0.1

    mask = np.zeros((100, 100), bool)
    assert check_track(mask, [1000], 0.0, Limits) == (["empty"], 0.0)
    mask[20:60, 20:45] = True  # 1000 px, off the border
    assert check_track(mask, [1000, 1000], 0.0, Limits) == ([], 1.0)
    flags, conf = check_track(mask, [3000], 0.0, Limits)  # a third of before: at the limit
    assert flags == [] and conf == pytest.approx(0.0, abs=1e-9)
    flags, _ = check_track(mask, [3100], 0.0, Limits)
    assert flags == ["area_jump"]
    stuck = np.zeros((100, 100), bool)
    stuck[:, :40] = True  # touches 40 + 40 + 98 of the 396 edge pixels
    assert edge_touch(stuck) == pytest.approx(178 / 396)
    assert "border" in check_track(stuck, [], 0.0, Limits)[0]
    assert "border" not in check_track(stuck, [], 0.4, Limits)[0]  # it touched before


def test_colour_model_uses_the_blue_channel():
    """Cloth and background that differ only in blue are told apart (OpenCV 5.1's 3-D
    back-projection binned blue as 0 and could not)."""
    color = np.zeros((40, 40, 3), np.uint8)
    color[:] = (100, 100, 30)
    color[10:30, 10:30] = (100, 100, 200)
    cloth = np.zeros((40, 40), bool)
    cloth[10:30, 10:30] = True
    model = ColourModel()
    model.learn(color, cloth, ~cloth, seed=0)
    assert np.array_equal(model.classify(color), cloth)


def test_prompt_from_mask_is_its_box_and_deepest_points():
    mask = np.zeros((100, 200), bool)
    mask[10:51, 20:61] = True  # 41 x 41 square, centre (40, 30)
    mask[60:81, 150:171] = True  # 21 x 21 square, centre (160, 70)
    prompt = Prompt.from_mask(mask, 3)
    assert prompt.box_xyxy == (20.0, 10.0, 171.0, 81.0)
    assert prompt.points_xy[:2] == ((40.0, 30.0), (160.0, 70.0))
    assert all(mask[int(y), int(x)] for x, y in prompt.points_xy)
    assert prompt.point_labels == (1,) * len(prompt.points_xy)
    assert Prompt.from_mask(np.zeros((5, 5), bool)) is None


def test_good_states_hold_the_colour_model_as_it_was_at_their_frame():
    """The last good state's colour model is a copy of the tracker's model as it stood at
    that frame (one copy shared while the model does not learn), never the live model,
    and never changed by the learning that follows (a restore goes back to it)."""
    from kerchief.segmentation import ClassicalTracker

    tracker = ClassicalTracker(ClassicalConfig(learn_frames=3, adapt_every=4))
    seen = []
    for frame, _ in SCENE.frames(30):
        tracker.step(frame)
        good = tracker._good
        if good is None or (seen and seen[-1][0] is good):
            continue
        model = tracker.colour
        assert good.colour is not model and good.colour.lut is model.lut
        stats = [(g.n, g.s.copy(), g.ss.copy()) for g in (model.cloth, model.background)]
        seen.append((good, stats))
    assert len({id(g.colour) for g, _ in seen}) > 2  # the model learnt in between
    for good, stats in seen:  # as they were when taken
        colour = good.colour
        for g, (n, s, ss) in zip((colour.cloth, colour.background), stats, strict=True):
            assert g.n == n and np.array_equal(g.s, s) and np.array_equal(g.ss, ss)
