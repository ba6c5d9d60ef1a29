"""Real RealSense recordings for tests, and the calibration of the D435 that made one.

The recordings come from public repositories (source, licence and checksum in
tests/data/README.md). They are looked for in ``tests/data/realsense/`` and in the
project's ``shared/data/realsense/`` folder beside the repository; a test that needs one
skips, naming the file and where it was looked for, when it is in neither.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from public_files import public_file

# librealsense's unit-test recording: one Intel RealSense D435, depth and colour 640x480 at
# 6 fps, 2 depth frames and 1 colour frame (tests/data/README.md).
D435_BAG = "single_depth_color_640x480.bag"
D435_BAG_SHA256 = "f52333d593babdd569425d032b8083b733cdc1c4bd0999c9b7f852fd6971f247"

# That camera's calibration as the recording stores it (pyrealsense2 2.59 reads it so):
# depth and colour intrinsics (width, height, fx, fy, ppx, ppy), depth units in metres,
# depth-to-colour extrinsics with librealsense's column-major rotation.
D435_DEPTH_K = (640, 480, 390.43145751953125, 390.43145751953125, 331.38787841796875,
                242.18734741210938)  # fmt: skip
D435_COLOR_K = (640, 480, 613.2036743164062, 613.4193115234375, 319.9388427734375,
                239.18299865722656)  # fmt: skip
D435_DEPTH_SCALE_M = 0.0010000000474974513
D435_ROTATION_COLUMN_MAJOR = (
    0.99986332654953, 0.01030866801738739, -0.01292696874588728,
    -0.010310042649507523, 0.9999468326568604, -3.9757887861924246e-05,
    0.012925871647894382, 0.00017303005733992904, 0.9999164342880249,
)  # fmt: skip
D435_TRANSLATION_M = (0.014311314560472965, 0.000602306448854506, 0.000610804243478924)


def d435_rotation() -> np.ndarray:
    """The row-major 3x3 rotation (depth -> colour) of that D435."""
    return np.asarray(D435_ROTATION_COLUMN_MAJOR, dtype=float).reshape(3, 3).T


def real_recording(name: str, sha256: str) -> Path:
    """Path of a real recording, or a skip that says where it was looked for."""
    return public_file(f"realsense/{name}", sha256, "real recording")
