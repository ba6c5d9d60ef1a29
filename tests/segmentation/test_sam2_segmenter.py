"""SAM-2 through the real sam2 builder/loader, with a checkpoint of random weights.

The checkpoint is written by a session fixture (never committed); tests check loading,
shapes, prompts, the streaming path against sam2's own JPEG-folder path, re-prompting
and bounded memory, not accuracy.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("sam2")

from kerchief.errors import ConfigError, MissingDependencyError  # noqa: E402
from kerchief.segmentation import ClassicalTracker, Prompt  # noqa: E402
from kerchief.segmentation.evaluate import iou  # noqa: E402
from kerchief.segmentation.sam2_segmenter import (  # noqa: E402
    DEFAULT_CONFIG,
    RepromptPolicy,
    Sam2Config,
    Sam2Segmenter,
    state_tensor_bytes,
)
from kerchief.segmentation.synthetic import StarScene  # noqa: E402

NO_REPROMPT = RepromptPolicy(enabled=False)
SMALL = StarScene(width=160, height=120, tip_px=40, depth_m=0.8)


@pytest.fixture(scope="session")
def random_checkpoint(tmp_path_factory):
    """{"model": state_dict} of a randomly initialised tiny SAM-2.1 (seeded)."""
    from sam2.build_sam import build_sam2_video_predictor

    torch.manual_seed(0)
    model = build_sam2_video_predictor(DEFAULT_CONFIG, None, device="cpu")
    path = tmp_path_factory.mktemp("sam2") / "random_sam2.1_hiera_t.pt"
    torch.save({"model": model.state_dict()}, path)
    return path


@pytest.fixture(scope="session")
def seg256(random_checkpoint):
    return Sam2Segmenter(Sam2Config(random_checkpoint, image_size=256, reprompt=NO_REPROMPT))


@pytest.fixture(scope="session")
def seg128(random_checkpoint):
    return Sam2Segmenter(Sam2Config(random_checkpoint, image_size=128, reprompt=NO_REPROMPT))


def test_real_loader_reads_the_checkpoint(random_checkpoint, seg256):
    saved = torch.load(random_checkpoint, weights_only=True)["model"]
    loaded = seg256.predictor.state_dict()
    assert set(saved) == set(loaded)
    name = "image_encoder.trunk.blocks.0.attn.qkv.weight"
    assert torch.equal(saved[name], loaded[name])
    assert seg256.predictor.image_size == 256 and seg256.device == "cpu"
    assert seg256.predictor.fill_hole_area == 0  # no CUDA extension here


def test_masks_have_the_frame_shape_and_box_prompt_works(seg128):
    frames = [f for f, _ in SMALL.frames(3)]
    box = Prompt(box_xyxy=(40.0, 20.0, 120.0, 100.0))
    masks = [r.mask for r in seg128.segment(frames, box)]
    assert len(masks) == 3
    assert all(m.shape == (120, 160) and m.dtype == bool for m in masks)


def _jpeg_folder_logits(predictor, folder, classical_mask, n, prompt=None):
    state = predictor.init_state(str(folder))
    if prompt is None:
        predictor.add_new_mask(state, 0, 1, classical_mask)
    else:
        points = np.asarray(prompt.points_xy, np.float32)
        labels = np.asarray(prompt.point_labels, np.int32)
        predictor.add_new_points_or_box(state, 0, 1, points=points, labels=labels,
                                        box=prompt.box_xyxy)  # fmt: skip
    return {i: m[0, 0].float().numpy() for i, _, m in predictor.propagate_in_video(state)}


def test_lazy_stream_equals_jpeg_folder_path(seg256, tmp_path):
    """Same frames (decoded from the same JPEGs), same classical first-frame mask: the
    streaming path and sam2's init_state/propagate_in_video give identical logits."""
    import cv2
    from PIL import Image

    n = 10
    for i, (frame, _) in enumerate(SMALL.frames(n)):
        cv2.imwrite(str(tmp_path / f"{i:05d}.jpg"), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
    frames = []
    for i, (frame, _) in enumerate(SMALL.frames(n)):
        rgb = np.array(Image.open(tmp_path / f"{i:05d}.jpg").convert("RGB"))
        frames.append(dataclasses.replace(frame, color=rgb))
    first_mask = ClassicalTracker(seg256.config.classical, seg256.seed).step(frames[0])
    assert first_mask.any()
    expected = _jpeg_folder_logits(seg256.predictor, tmp_path, first_mask, n)
    # the model reads the length; a mask prompt as the JPEG path above is given
    seg = dataclasses.replace(seg256.config, num_frames=n, auto_prompt="mask")
    streaming = Sam2Segmenter.__new__(Sam2Segmenter)
    streaming.__dict__.update(seg256.__dict__, config=seg)
    got = dict(streaming.segment_logits(iter(frames)))
    assert sorted(got) == sorted(expected) == list(range(n))
    for i in range(n):
        np.testing.assert_array_equal(got[i], expected[i])
    assert any(np.any(expected[i] > 0) for i in range(n))


def test_automatic_box_and_points_prompt_equals_sam2s_own_path(seg128, tmp_path):
    """The default first-frame prompt is the classical mask's box and the points deepest
    inside it, given to SAM-2 as a box-and-points prompt: the same logits as sam2's
    JPEG-folder path prompted with that box and those points."""
    import cv2
    from PIL import Image

    n = 6
    frames = []
    for i, (frame, _) in enumerate(SMALL.frames(n)):
        cv2.imwrite(str(tmp_path / f"{i:05d}.jpg"), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
        rgb = np.array(Image.open(tmp_path / f"{i:05d}.jpg").convert("RGB"))
        frames.append(dataclasses.replace(frame, color=rgb))
    first_mask = ClassicalTracker(seg128.config.classical, seg128.seed).step(frames[0])
    prompt = Prompt.from_mask(first_mask, seg128.config.prompt_points)
    assert len(prompt.points_xy) == 3 and all(
        first_mask[int(y), int(x)] for x, y in prompt.points_xy
    )
    expected = _jpeg_folder_logits(seg128.predictor, tmp_path, first_mask, n, prompt)
    streaming = Sam2Segmenter.__new__(Sam2Segmenter)
    streaming.__dict__.update(
        seg128.__dict__, config=dataclasses.replace(seg128.config, num_frames=n)
    )
    assert streaming.config.auto_prompt == "box_points"
    got = dict(streaming.segment_logits(iter(frames)))
    for i in range(n):
        np.testing.assert_array_equal(got[i], expected[i])
    inputs = streaming.state["point_inputs_per_obj"][0][0]
    assert inputs["point_labels"].tolist() == [[2, 3, 1, 1, 1]]  # box corners, then points


def test_confidence_and_flags_and_the_cuda_switches_on_cpu(seg128):
    masks = []
    frames = [f for f, _ in SMALL.frames(3)]
    for result, frame in zip(seg128.segment(iter(frames)), frames, strict=True):
        mask = result.mask
        masks.append(mask)
        assert result.frame is frame  # each result carries the frame it segmented
        assert 0.0 <= result.confidence <= 1.0
        assert result.flags in ("", "empty", "reprompt")
        assert (result.flags == "empty") == (not mask.any())
    described = seg128.describe()
    assert (described["vos_optimized"], described["bf16"], described["resize_on_device"]) == (
        False, False, False,
    )  # fmt: skip
    assert seg128.resize == "pil" and seg128.bf16 is False
    for flag in ("vos_optimized", "bf16", "resize_on_device"):
        with pytest.raises(ConfigError, match="needs a CUDA device"):
            Sam2Config("x.pt", **{flag: True}).on_cuda(True, "cpu")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_memory_stays_flat_over_a_long_stream(seg256):
    scene = StarScene(width=96, height=72, tip_px=24, colour_noise=4.0)
    # the pruning window (keep_frames 16) fills by frame ~17: the second half, frames 60..119,
    # runs at steady state for 60 frames, long enough for a per-frame leak to show
    n = 120
    bytes_per_frame, rss = [], []
    for _ in seg256.segment_logits(f for f, _ in scene.frames(n)):
        bytes_per_frame.append(state_tensor_bytes(seg256.state))
        rss.append(_rss_bytes())
        assert len(seg256.state["images"]._images) <= 2
        assert len(seg256.state["output_dict_per_obj"][0]["non_cond_frame_outputs"]) <= 17
    half = n // 2
    assert max(bytes_per_frame[half:]) == min(bytes_per_frame[half:]) == bytes_per_frame[half]
    assert rss[-1] - rss[half] < 32 * 2**20


def test_state_growth_is_detected_without_pruning(seg128):
    """Control for the test above: with pruning off the same measure grows."""
    unpruned = Sam2Segmenter.__new__(Sam2Segmenter)
    unpruned.__dict__.update(
        seg128.__dict__, config=dataclasses.replace(seg128.config, keep_frames=10**9)
    )
    sizes = [
        state_tensor_bytes(unpruned.state)
        for _ in unpruned.segment_logits(f for f, _ in SMALL.frames(30))
    ]
    assert sizes[-1] > sizes[19] > sizes[10]


def test_reprompt_when_track_disagrees_with_classical(random_checkpoint, seg128):
    policy = RepromptPolicy(
        min_iou_with_classical=0.9, min_gap_frames=3, area_collapse_fraction=None
    )
    seg = Sam2Segmenter.__new__(Sam2Segmenter)
    seg.__dict__.update(
        seg128.__dict__,
        config=dataclasses.replace(
            seg128.config, reprompt=policy, max_cond_frames=2, auto_prompt="mask"
        ),
    )
    frames = [f for f, _ in SMALL.frames(14)]
    masks = [r.mask for r in seg.segment(frames)]
    classical = list(ClassicalTracker(seg.config.classical, seg.seed).step(f) for f in frames)
    # random weights never agree with the cloth: it re-prompts every min_gap frames ...
    assert seg.reprompted_frames == [3, 6, 9, 12]
    # ... and a mask prompt is passed through as the frame's output (through the model's
    # 32x32 low-resolution mask, hence not exact), unlike the random tracker's own output
    for i in seg.reprompted_frames:
        assert iou(masks[i], classical[i]) > 0.7
        assert iou(masks[i], classical[i]) > iou(masks[i - 1], classical[i - 1]) + 0.3
    assert len(seg.state["output_dict_per_obj"][0]["cond_frame_outputs"]) == 2


def test_missing_checkpoint_says_where_weights_come_from(tmp_path):
    with pytest.raises(ConfigError, match=r"--sam2-checkpoint") as info:
        Sam2Segmenter(Sam2Config(tmp_path / "nope.pt"))
    assert "sam2.1_hiera_tiny.pt" in str(info.value) and "facebookresearch/sam2" in str(info.value)
    with pytest.raises(ConfigError, match="needs a checkpoint"):
        Sam2Segmenter(Sam2Config(None))


def test_checkpoint_that_does_not_match_is_refused(random_checkpoint, tmp_path):
    sd = torch.load(random_checkpoint, weights_only=True)["model"]
    sd.pop(next(iter(sd)))
    bad = tmp_path / "partial.pt"
    torch.save({"model": sd}, bad)
    with pytest.raises(ConfigError, match="could not be loaded"):
        Sam2Segmenter(Sam2Config(bad, image_size=128))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="could not be loaded"):
        Sam2Segmenter(Sam2Config(junk, image_size=128))


def test_unknown_config_name_is_refused(random_checkpoint):
    with pytest.raises(ConfigError, match="not found in the sam2 package"):
        Sam2Segmenter(Sam2Config(random_checkpoint, config_name="configs/nope.yaml"))


@pytest.mark.parametrize(
    "kwargs,needle", [({"image_size": 100}, "multiple of 32"), ({"keep_frames": 8}, ">= 16")]
)
def test_bad_sam2_options(kwargs, needle):
    with pytest.raises(ConfigError, match=needle):
        Sam2Config("x.pt", **kwargs)


def test_missing_sam2_package_gives_pip_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "sam2.build_sam", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'kerchief\[sam2\]'"):
        Sam2Segmenter(Sam2Config("x.pt"))


def test_segment_command_with_sam2_writes_masks(random_checkpoint, tmp_path, capsys):
    import json

    from kerchief.capture.manifest import SessionManifest, default_camera
    from kerchief.capture.session_writer import SessionWriter
    from kerchief.cli import main
    from kerchief.sinks.mask_store import iter_masks

    with SessionWriter(
        tmp_path / "s", SessionManifest(camera=default_camera(160, 120)), with_can=False
    ) as w:
        for frame, _ in SMALL.frames(4):
            w.write_frame(frame.color, frame.depth, host_t_ns=10 + frame.t_ns)
    argv = ["segment", str(tmp_path / "s"), "--segmenter", "sam2", "--sam2-checkpoint"]
    argv += [str(random_checkpoint), "--sam2-image-size", "128", "--sam2-device", "cpu", "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 4 and summary["segmenter"]["segmenter"] == "sam2"
    assert summary["segmenter"]["num_frames"] == 4
    masks = list(iter_masks(tmp_path / "s" / "derived" / "masks"))
    assert [m[0] for m in masks] == [0, 1, 2, 3] and masks[0][2].shape == (120, 160)


def test_live_twin_takes_the_sam2_options(random_checkpoint, tmp_path, capsys):
    """``live --segmenter sam2`` takes the same SAM-2 options as process."""
    import json

    from kerchief.cli import main

    argv = ["live", "--camera", "sim", "--can", "sim", "--duration-s", "0.5", "--no-viewer",
            "--save", str(tmp_path / "l.rrd"), "--segmenter", "sam2", "--sam2-checkpoint",
            str(random_checkpoint), "--sam2-image-size", "128", "--sam2-device", "cpu", "--json"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    result = json.loads(capsys.readouterr().out)
    assert result["frames_logged"] >= 1
    assert main(["live", "--camera", "sim", "--sam2-checkpoint", "x.pt", "--no-viewer",
                 "--save", str(tmp_path / "m.rrd")]) == 2  # fmt: skip
    assert "only used with --segmenter sam2" in capsys.readouterr().err
