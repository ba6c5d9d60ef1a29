"""`kerchief area`, `kerchief segment` and the mask store, end to end through the CLI."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from kerchief.cli import main
from kerchief.errors import DataError
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.synthetic import StarScene
from kerchief.sinks.mask_store import (
    MaskWriter,
    iter_masks,
    read_mask_manifest,
)

FX = FY = 600.0


def _disc(tmp_path, radius_px=80, depth_mm=1000, holes=False):
    h, w = 240, 320
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - 160) ** 2 + (yy - 120) ** 2 <= radius_px**2).astype(np.uint8) * 255
    depth = np.full((h, w), depth_mm, np.uint16)
    if holes:
        depth[::2, ::2] = 0
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    return mask, depth


def cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_area_json_on_a_known_disc(tmp_path, capsys):
    mask, _ = _disc(tmp_path, holes=True)
    code, out, _ = cli(
        capsys, "area", "--mask", str(tmp_path / "m.png"), "--depth", str(tmp_path / "d.png"),
        "--fx", "600", "--fy", "600", "--json",
    )  # fmt: skip
    assert code == 0
    data = json.loads(out)
    assert {
        "mask_px",
        "median_depth_m",
        "area_m2_median",
        "area_m2_per_pixel",
        "valid_depth_fraction",
    } <= set(data)
    n = int(np.count_nonzero(mask))
    assert data["mask_px"] == n
    assert data["median_depth_m"] == pytest.approx(1.0)
    assert data["area_m2_median"] == pytest.approx(n / FX / FY)
    # 80 px at 1 m with f = 600 px is a disc of radius 0.1333 m
    assert data["area_m2_median"] == pytest.approx(math.pi * (80 / 600) ** 2, rel=0.01)
    assert data["valid_depth_fraction"] == pytest.approx(0.75, abs=0.01)


def test_area_npy_float_metres_and_depth_scale(tmp_path, capsys):
    mask, depth = _disc(tmp_path)
    np.save(tmp_path / "d.npy", depth.astype(np.float32) / 1000)
    code, out, _ = cli(
        capsys,
        "area",
        "--mask",
        str(tmp_path / "m.png"),
        "--depth",
        str(tmp_path / "d.npy"),
        "--fx",
        "600",
        "--fy",
        "600",
        "--json",
    )
    assert code == 0 and json.loads(out)["median_depth_m"] == pytest.approx(1.0)
    np.save(tmp_path / "d10.npy", (depth // 10).astype(np.uint16))  # centimetres
    code, out, _ = cli(
        capsys,
        "area",
        "--mask",
        str(tmp_path / "m.png"),
        "--depth",
        str(tmp_path / "d10.npy"),
        "--fx",
        "600",
        "--fy",
        "600",
        "--depth-scale",
        "0.01",
        "--json",
    )
    assert code == 0 and json.loads(out)["median_depth_m"] == pytest.approx(1.0)
    code, out, _ = cli(
        capsys,
        "area",
        "--mask",
        str(tmp_path / "m.png"),
        "--depth",
        str(tmp_path / "d.png"),
        "--fx",
        "600",
        "--fy",
        "600",
    )
    assert code == 0 and "cm^2" in out


def test_area_of_an_empty_mask_is_flagged(tmp_path, capsys):
    _disc(tmp_path)
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((240, 320), np.uint8))
    code, out, _ = cli(
        capsys,
        "area",
        "--mask",
        str(tmp_path / "empty.png"),
        "--depth",
        str(tmp_path / "d.png"),
        "--fx",
        "600",
        "--fy",
        "600",
        "--json",
    )
    data = json.loads(out)
    assert code == 0 and data["mask_px"] == 0 and data["area_m2_median"] is None
    assert data["flags"] == ["empty_mask"]


@pytest.mark.parametrize(
    "change,needle",
    [
        ({"--mask": "missing.png"}, "does not exist"),
        ({"--depth": "missing.npy"}, "does not exist"),
        ({"--depth": "junk.png"}, "not a readable image"),
        ({"--depth": "junk.npy"}, "not a readable .npy"),
        ({"--depth": "small.png"}, "does not match"),
        ({"--fx": "-3"}, "fx must be a positive"),
        ({"--fy": "nan"}, "fy must be a positive"),
        ({"--depth-scale": "0"}, "--depth-scale must be a positive"),
        ({"--depth": "rgb.png"}, "one channel"),
    ],
)
def test_area_bad_inputs_give_one_line_and_exit_2(tmp_path, capsys, change, needle):
    _disc(tmp_path)
    (tmp_path / "junk.png").write_bytes(b"nope")
    (tmp_path / "junk.npy").write_bytes(b"nope")
    cv2.imwrite(str(tmp_path / "small.png"), np.ones((10, 10), np.uint16))
    cv2.imwrite(str(tmp_path / "rgb.png"), np.ones((240, 320, 3), np.uint8))
    args = {"--mask": "m.png", "--depth": "d.png", "--fx": "600", "--fy": "600"}
    args.update(change)
    argv = ["area"]
    for k, v in args.items():
        argv += [k, str(tmp_path / v) if k in ("--mask", "--depth") else v]
    code, _, err = cli(capsys, *argv)
    assert code == 2
    assert needle in err and err.count("\n") == 1


def test_mask_store_round_trip_in_chunks(tmp_path):
    rng = np.random.default_rng(0)
    masks = rng.random((23, 37, 41)) > 0.5
    w = MaskWriter(tmp_path / "masks", chunk_frames=10, meta={"segmenter": {"segmenter": "x"}})
    for i, m in enumerate(masks):
        w.add(100 + i, 1000 * i, m)
    assert not (tmp_path / "masks").exists()  # built aside, swapped in at close
    w.close()
    doc = read_mask_manifest(tmp_path / "masks")
    assert doc["complete"] and doc["frames"] == 23 and len(doc["chunks"]) == 3
    back = list(iter_masks(tmp_path / "masks"))
    assert [b[0] for b in back] == list(range(100, 123))
    assert [b[1] for b in back] == [1000 * i for i in range(23)]
    np.testing.assert_array_equal(np.stack([b[2] for b in back]), masks)
    assert not list((tmp_path / "masks").glob(".*tmp"))  # no temp files left behind


def test_mask_store_refuses_mixed_shapes_and_bad_folders(tmp_path):
    w = MaskWriter(tmp_path / "m", chunk_frames=4)
    w.add(0, 0, np.zeros((4, 4), bool))
    with pytest.raises(DataError, match="earlier ones"):
        w.add(1, 1, np.zeros((5, 4), bool))
    with pytest.raises(DataError, match="run 'kerchief segment' first"):
        list(iter_masks(tmp_path / "nothing"))


def _write_session(root, n=12):
    from kerchief.capture.manifest import SessionManifest, default_camera
    from kerchief.capture.session_writer import SessionWriter

    scene = StarScene(width=320, height=240, tip_px=70)
    manifest = SessionManifest(camera=default_camera(320, 240))
    truths = []
    with SessionWriter(root, manifest, with_can=False) as w:
        for frame, truth in scene.frames(n):
            w.write_frame(frame.color, frame.depth, host_t_ns=1_000 + frame.t_ns)
            truths.append(truth)
    return truths


def test_segment_command_writes_masks_of_a_session(tmp_path, capsys):
    truths = _write_session(tmp_path / "s")
    code, out, _ = cli(capsys, "segment", str(tmp_path / "s"), "--chunk-frames", "5", "--json")
    assert code == 0
    summary = json.loads(out)
    assert summary["frames"] == 12 and summary["chunks"] == 3 and summary["empty_masks"] == 0
    back = list(iter_masks(tmp_path / "s" / "derived" / "masks"))
    assert [b[0] for b in back] == list(range(12))
    # the session stores JPEG colour: masks still match the rendered truth closely
    assert min(iou(m, t) for (_, _, m), t in zip(back, truths, strict=True)) > 0.97


def test_segment_command_with_box_and_bad_flags(tmp_path, capsys):
    _write_session(tmp_path / "s", n=3)
    code, _, _ = cli(
        capsys, "segment", str(tmp_path / "s"), "--prompt-box", "60,20,260,220", "--quiet"
    )
    assert code == 0
    code, _, err = cli(capsys, "segment", str(tmp_path / "s"), "--prompt-box", "1,2,3")
    assert code == 2 and "four numbers" in err
    code, _, err = cli(
        capsys,
        "segment",
        str(tmp_path / "s"),
        "--segmenter",
        "sam2",
        "--sam2-checkpoint",
        str(tmp_path / "none.pt"),
    )
    assert code == 2 and "--sam2-checkpoint" in err and "sam2.1_hiera_tiny.pt" in err
    code, _, err = cli(capsys, "segment", str(tmp_path / "nope"))
    assert code == 2 and "not a session folder" in err
