"""Real photographs of cloth for tests, with the reference masks drawn for them.

The photographs are public files (source, licence and sha256 in tests/data/README.md),
never committed: they are looked for, unchanged, in the project's ``shared/data/cloth/``
folder beside the repository and in ``tests/data/cloth/``; a test that needs one skips,
naming the file and where it was looked for, when it is in neither. The frames the tests
use are derived from them here, in memory (a tile cut out, scaled to at most 640 px wide
with ``cv2.INTER_AREA``), and ``tests/data/cloth/<source>/polygons.json`` (committed: we
drew them) holds the reference outlines at that size.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from public_files import public_file

ROOT = Path(__file__).resolve().parents[1]
POLYGONS = ROOT / "tests" / "data" / "cloth"

FILES = {  # source -> file name -> sha256 of the file as its repository holds it
    "clopema": {
        "cloC00023.png": "098b8060ce33041b57f40a170654078770896666d4539ec7d062de1f3e89168a",
        "cloC01158.png": "a6d2d35a6e844e19fb0944592819ba8d3402d1b28fe6984cce686bb139e46db3",
        "cloC02321.png": "99954af4fba98f92008ee39fa87a65c78d6987f3c31b5427f512720371a86b5d",
    },
    "artf": {"examples.png": "9e42f30d89e57b2da280e8deec0fd771ea728a8574de640f6a476d0fa8f847e5"},
    "folding": {
        "towels.jpg": "2423e463333ddafbb022559a10296a38d71071bd598d702d8c8d18ecd1f2a86b",
        "shirts.jpg": "aae6830c67ce247ee96f30dafe0935278a81a3aeb7db6a67f6dec78972889ea9",
    },
}
# frame name -> (file, tile x0, y0, x1, y1 in the file or None)
FRAMES = {
    "clopema": {n: (f"{n}.png", None) for n in ("cloC00023", "cloC01158", "cloC02321")},
    "artf": {
        "examples_tl": ("examples.png", (0, 0, 512, 256)),
        "examples_tr": ("examples.png", (512, 0, 1024, 256)),
        "examples_bl": ("examples.png", (0, 256, 512, 512)),
        "examples_br": ("examples.png", (512, 256, 1024, 512)),
    },
    "folding": {"towels": ("towels.jpg", None), "shirts": ("shirts.jpg", None)},
}
SOURCES = tuple(FRAMES)


@cache
def _verified(source: str, name: str) -> Path:
    return public_file(f"cloth/{source}/{name}", FILES[source][name], "real photograph")


def frame_bgr(source: str, frame: str) -> np.ndarray:
    """The test frame (BGR uint8) derived from its public file, or a skip."""
    name, tile = FRAMES[source][frame]
    image = cv2.imread(str(_verified(source, name)), cv2.IMREAD_COLOR)
    if tile is not None:
        x0, y0, x1, y1 = tile
        image = image[y0:y1, x0:x1]
    if image.shape[1] > 640:
        s = 640 / image.shape[1]
        image = cv2.resize(image, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(image)


def reference(source: str) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(frame name, RGB frame, reference mask, pixels that count) of a source's frames."""
    out = []
    entries = json.loads((POLYGONS / source / "polygons.json").read_text())
    assert sorted(entries) == sorted(FRAMES[source])
    for name, entry in entries.items():
        bgr = frame_bgr(source, name)
        assert [bgr.shape[1], bgr.shape[0]] == entry["size_wh"]
        truth = np.zeros(bgr.shape[:2], np.uint8)
        polygons = [np.round(np.asarray(p)).astype(np.int32) for p in entry["polygons_xy"]]
        cv2.fillPoly(truth, polygons, 1)
        care = np.ones(bgr.shape[:2], np.uint8)
        for x, y, r in entry.get("ignore_circles_xyr", []):  # keypoint dots drawn on the frame
            cv2.circle(care, (x, y), r, 0, -1)
        out.append((name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), truth > 0, care > 0))
    return out
