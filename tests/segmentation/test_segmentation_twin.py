"""Classical segmenter + pinhole area on a synthetic-twin session against its truth.

The twin renders the simulated cloth (a fan of triangles through the 8 particles) with
a pinhole camera on the spin axis: JPEG colour, depth noise ~ Z^2, holes. Its truth
gives ``silhouette_area_m2`` (the per-pixel form on the noise-free silhouette and depth)
and ``unfolding`` (shoelace of the particles projected on the rotation plane). A camera
can only see the first: when the cloth folds over itself or leaves the plane the two
differ by up to ~0.2, so the segmentation is held to the camera truth.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from kerchief.capture.session_reader import SessionReader
from kerchief.metrics import pinhole_area, unfolding_ratio
from kerchief.segmentation import ClassicalConfig, ClassicalSegmenter
from kerchief.segmentation.evaluate import iou
from kerchief.segmentation.soft_edge import edge_coverage
from kerchief.stage.measure import Calibration
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session
from kerchief.twin.truth import read_truth


@pytest.fixture(scope="module")
def twin_session(tmp_path_factory):
    out = tmp_path_factory.mktemp("twin") / "session"
    config = TwinConfig(camera=TwinCamera(width=320, height=240), write_masks=True)
    record_twin_session(out, "accel", duration_s=4.0, seed=1, config=config)
    return out


def test_classical_unfolding_within_003_of_twin_truth(twin_session):
    reader = SessionReader(twin_session)
    manifest = reader.manifest
    calibration = Calibration.from_manifest(manifest)  # the twin's depth is its own sensor's
    intr = calibration.measuring
    ref = manifest.handkerchief.unfolded_area_m2
    truth = read_truth(twin_session).set_index("index")
    seg = ClassicalSegmenter(ClassicalConfig(depth_scale=manifest.camera.depth_scale_m))
    frames = [calibration.registered(f) for f in reader.frames()]
    assert len(frames) > 100
    err_pp, err_med, ious = [], [], []
    for result in seg.segment(frames):
        frame, mask = result.frame, result.mask
        row = truth.loc[frame.index]
        camera_truth = row.unfolding  # the projected cloth's area over the unfolded one
        area = pinhole_area(mask, frame.depth, intr.fx, intr.fy, intr.depth_scale,
                            cx=intr.cx, cy=intr.cy, coverage=edge_coverage(frame.color, mask))  # fmt: skip
        err_pp.append(abs(unfolding_ratio(area.area_m2_per_pixel, ref) - camera_truth))
        err_med.append(abs(unfolding_ratio(area.area_m2_median, ref) - camera_truth))
        silhouette = cv2.imread(str(twin_session / "truth" / "masks" / f"{frame.index:06d}.png"), 0)
        ious.append(iou(mask, silhouette > 0))
    err_pp, err_med = np.asarray(err_pp), np.asarray(err_med)
    assert np.mean(err_pp < 0.03) >= 0.95
    assert np.mean(ious) > 0.95
    # the paper's median form drifts on the non-planar cloth; the per-pixel form does not
    assert np.mean(err_pp) < np.mean(err_med)


def test_window_around_the_last_mask_gives_the_whole_frame_masks(twin_session):
    """The speed-up of classifying only around the last mask changes no pixel."""
    reader = SessionReader(twin_session)
    scale = reader.manifest.camera.depth_scale_m
    frames = list(reader.frames())
    full = ClassicalSegmenter(ClassicalConfig(depth_scale=scale, roi=False)).segment(frames)
    windowed = ClassicalSegmenter(ClassicalConfig(depth_scale=scale, roi=True)).segment(frames)
    for a, b in zip(full, windowed, strict=True):
        assert a.frame is b.frame and np.array_equal(a.mask, b.mask)
