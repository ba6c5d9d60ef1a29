"""`kerchief area --session` and `kerchief rig measure-cloth` measure through process's stage.

The reference is process's own ``metrics.parquet`` of a session whose stored rig sets the
segmenter and a first-frame prompt: the area of a frame's stored mask, and the segmented
area of the first frame, equal that frame's row exactly.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from kerchief.capture.rig import Rig
from kerchief.capture.rig_fields import RigFields, RigSegmentation
from kerchief.cli import main
from kerchief.sinks.mask_store import iter_masks
from session_copies import copy_session

AREA_COLUMNS = {  # frame_area output -> metrics column
    "mask_px": "mask_px",
    "area_m2_median": "area_m2",
    "area_m2_per_pixel": "area_m2_per_pixel",
    "median_depth_m": "median_depth_m",
    "valid_depth_fraction": "valid_depth_fraction",
}


def _cli(capsys, *argv: str) -> dict:
    assert main([*argv, "--json"]) == 0, capsys.readouterr().err
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def prompted_session(small_twin_session, tmp_path_factory):
    """The small twin session with a rig whose segmentation sets a box around the cloth
    (from a first, unprompted processing run), processed with those defaults."""
    root = tmp_path_factory.mktemp("frame-area")
    first = copy_session(small_twin_session, root / "first")
    assert main(["process", str(first), "--no-report", "--no-sim", "--json"]) == 0
    _, _, mask = next(iter_masks(first / "derived" / "masks"))
    ys, xs = np.nonzero(mask)
    box = f"{max(xs.min() - 6, 0)},{max(ys.min() - 6, 0)},{xs.max() + 7},{ys.max() + 7}"
    session = copy_session(small_twin_session, root / "prompted")
    rig = Rig(RigFields(segmentation=RigSegmentation(segmenter="classical", prompt_box=box)))
    rig.attach(session, keep_shape=True)
    assert main(["process", str(session), "--no-report", "--no-sim", "--json"]) == 0
    return session, box


def test_area_of_a_stored_mask_equals_the_frames_row(prompted_session, tmp_path, capsys):
    session, _ = prompted_session
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet").set_index("frame_index")
    masks = {i: m for i, _, m in iter_masks(session / "derived" / "masks")}
    for index in (0, len(masks) // 2, max(masks)):
        png = tmp_path / f"mask{index}.png"
        cv2.imwrite(str(png), masks[index].astype(np.uint8) * 255)
        data = _cli(capsys, "area", "--session", str(session), "--frame", str(index),
                    "--mask", str(png))  # fmt: skip
        assert data["registered"] and data["mask_px"] > 0
        for key, column in AREA_COLUMNS.items():
            assert data[key] == metrics.loc[index, column], (index, key)


def test_measure_cloth_segments_with_the_rigs_prompt_as_process_does(prompted_session, capsys):
    session, box = prompted_session
    metrics = pd.read_parquet(session / "derived" / "metrics.parquet").set_index("frame_index")
    data = _cli(capsys, "rig", "measure-cloth", str(session), "--frame", "0")
    assert data["options"]["prompt_box"] == box  # the rig's default reached the segmenter
    for key, column in AREA_COLUMNS.items():
        assert data[key] == metrics.loc[0, column], key
    assert data["seg_confidence"] == metrics.loc[0, "seg_confidence"]
    assert data["unfolded_area_m2"] == data["area_m2_per_pixel"] > 0


def test_a_mask_of_another_size_is_refused(prompted_session, tmp_path, capsys):
    session, _ = prompted_session
    png = tmp_path / "small.png"
    cv2.imwrite(str(png), np.full((10, 10), 255, np.uint8))
    code = main(["area", "--session", str(session), "--frame", "0", "--mask", str(png)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "draw it on the colour frame" in err and "\n" not in err
