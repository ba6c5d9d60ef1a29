"""``kerchief segment --export-masks DIR --eval GT_DIR``: PNG masks out, IoU against reference
masks in, on a twin session (its noise-free silhouettes are the reference) and on a real
photograph imported as a colour-only folder (hand-drawn reference, tests/cloth_samples.py)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cloth_samples import reference
from kerchief.cli import main
from kerchief.errors import DataError
from kerchief.segmentation.evaluate import evaluate_masks, reference_masks
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session


def cli(capsys, *argv):
    rc = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else err)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    out = tmp_path_factory.mktemp("seg") / "twin"
    config = TwinConfig(camera=TwinCamera(width=160, height=120), write_masks=True)
    record_twin_session(out, "accel", duration_s=1.5, seed=3, config=config)
    return out


def own_iou(a_png: Path, b_png: Path) -> float:
    a, b = cv2.imread(str(a_png), 0) > 0, cv2.imread(str(b_png), 0) > 0
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


def test_export_and_eval_on_a_twin_session(twin, tmp_path, capsys):
    truth = twin / "truth" / "masks"
    rc, out = cli(capsys, "segment", str(twin), "--export-masks", str(tmp_path / "png"),
                  "--eval", str(truth))  # fmt: skip
    assert rc == 0, out
    files = sorted((tmp_path / "png").glob("mask_*.png"))
    assert len(files) == out["frames"] == out["exported_masks"]["files"] > 30
    first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
    assert first.dtype == np.uint8 and set(np.unique(first)) <= {0, 255}
    ev = out["eval"]
    assert ev["frames"] == len(list(truth.glob("*.png"))) == len(files)
    # the reported IoU is the one computed here from the two PNG files
    for name in files[::7]:
        index = int(name.stem.split("_")[1])
        assert ev["iou_per_frame"][str(index)] == pytest.approx(
            own_iou(name, truth / f"{index:06d}.png"), abs=1e-6
        )
    values = list(ev["iou_per_frame"].values())
    assert ev["mean_iou"] == pytest.approx(np.mean(values)) and ev["min_iou"] == min(values)
    assert ev["frames_below_threshold"] == [
        int(k) for k, v in ev["iou_per_frame"].items() if v < 0.9
    ]
    assert ev["mean_iou"] > 0.9


def test_eval_of_a_real_photograph_imported_without_depth(tmp_path, capsys):
    """A real frame (the black jeans on a wood floor), repeated as a 3-frame folder with
    zero depth: segment on colour alone reaches the hand-drawn reference."""
    name, rgb, truth, _ = reference("clopema")[0]
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    truth = np.where(truth, 255, 0).astype(np.uint8)
    src, gt = tmp_path / "src", tmp_path / "gt"
    for sub in ("rgb", "depth"):
        (src / sub).mkdir(parents=True)
    gt.mkdir()
    for i in range(3):
        t = f"5.{i * 33333:06d}"
        cv2.imwrite(str(src / "rgb" / f"{t}.png"), bgr)
        cv2.imwrite(str(src / "depth" / f"{t}.png"), np.zeros(bgr.shape[:2], np.uint16))
        cv2.imwrite(str(gt / f"frame{i:03d}_gt.png"), truth)
    assert cli(capsys, "import", "folder", str(src), "--out", str(tmp_path / "s"))[0] == 0
    rc, out = cli(capsys, "segment", str(tmp_path / "s"), "--eval", str(gt))
    assert rc == 0, out
    ev = out["eval"]
    assert ev["frames"] == 3 and ev["min_iou"] >= 0.9 and ev["frames_below_threshold"] == []


def test_a_prompt_box_outside_the_frame_is_one_line_error(twin, capsys):
    rc, err = cli(capsys, "segment", str(twin), "--prompt-box", "700,500,900,600")
    assert rc == 2 and "outside the 160x120 frame" in err and err.count("\n") == 1
    rc, err = cli(capsys, "segment", str(twin), "--prompt-point", "80,500")
    assert rc == 2 and "outside the 160x120 frame" in err


def test_eval_errors_are_clear(twin, tmp_path, capsys):
    rc, err = cli(capsys, "segment", str(twin), "--eval", str(tmp_path / "none"))
    assert rc == 2 and "no such folder" in err
    (tmp_path / "gt").mkdir()
    cv2.imwrite(str(tmp_path / "gt" / "a_7.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "gt" / "b_007.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(DataError, match="both frame 7"):
        reference_masks(tmp_path / "gt")
    (tmp_path / "gt" / "b_007.png").unlink()
    with pytest.raises(DataError, match="is 4x4, the frame is 160x120"):
        evaluate_masks([(7, 0, np.zeros((120, 160), bool))], tmp_path / "gt")
    with pytest.raises(DataError, match="matches a frame"):
        evaluate_masks([(8, 0, np.zeros((120, 160), bool))], tmp_path / "gt")
