"""Image folders in the TUM RGB-D layout: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``.

Each list file has lines ``timestamp filename`` (seconds, ``#`` comments). Without list
files, images are paired by sorted order and file names must be timestamps in seconds
(as TUM names them). Color and depth are associated by nearest timestamp within
``max_dt_s`` (TUM's associate.py uses 0.02 s). TUM depth PNGs hold 5000 units per metre
and are registered to the colour camera already (one set of intrinsics for both), so the
manifest says ``depth_registered``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from kerchief.capture.manifest import CameraModel, IntrinsicsModel, _describe
from kerchief.capture.problems import Problems
from kerchief.capture.safe_io import (
    MAX_IMAGE_PIXELS,
    MAX_UNKNOWN_IMAGE_BYTES,
    PathGuard,
    image_size,
    read_bounded,
)
from kerchief.capture.session_reader import read_rgbd
from kerchief.capture.sources.base import FrameSource
from kerchief.errors import DataError
from kerchief.types import Frame

TUM_DEPTH_SCALE_M = 1.0 / 5000.0
# TUM "freiburg1" defaults, used only when the caller gives no intrinsics
TUM_FR1 = dict(fx=517.3, fy=516.5, cx=318.6, cy=255.3)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def seconds_to_ns(text: str) -> int:
    """Exact decimal seconds -> integer ns (no float rounding for 10-digit epoch times)."""
    text = text.strip()
    whole, _, frac = text.partition(".")
    if not (whole.lstrip("-").isdigit() and (frac == "" or frac.isdigit())):
        raise ValueError(f"not a timestamp: {text!r}")
    return int(whole) * 1_000_000_000 + int((frac + "000000000")[:9]) * (
        -1 if whole.startswith("-") else 1
    )


def _read_list(root: Path, sub: str, problems: Problems) -> list[tuple[int, str]]:
    listing = root / f"{sub}.txt"
    entries: list[tuple[int, str]] = []
    if listing.exists():
        for n, line in enumerate(listing.read_text(encoding="utf-8").splitlines(), start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            parts = line.split()
            try:
                entries.append((seconds_to_ns(parts[0]), parts[1]))
            except (ValueError, IndexError):
                problems.add("malformed_list_line", f"{listing.name} line {n}: {line!r}; skipped")
        return entries
    folder = root / sub
    if not folder.is_dir():
        raise DataError(f"{root}: no {sub}/ folder and no {sub}.txt (TUM layout expected)")
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() in IMAGE_SUFFIXES:
            try:
                entries.append((seconds_to_ns(p.stem), f"{sub}/{p.name}"))
            except ValueError:
                raise DataError(
                    f"{p}: without {sub}.txt, image names must be timestamps in seconds"
                ) from None
    return entries


class ImageFolderSource(FrameSource):
    def __init__(
        self,
        root: str | os.PathLike,
        intrinsics: IntrinsicsModel | None = None,
        depth_scale_m: float = TUM_DEPTH_SCALE_M,
        fps: float | None = None,
        max_dt_s: float = 0.02,
    ) -> None:
        super().__init__()
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: image folder not found")
        self._guard = PathGuard(self.root)
        self.problems = Problems()
        self._intrinsics = intrinsics
        self._depth_scale_m = depth_scale_m
        self._fps = fps
        self._max_dt_ns = int(max_dt_s * 1e9)
        self._pairs: list[tuple[int, str, str]] = []
        self._pos = 0
        self._size: tuple[int, int] | None = None

    def _open(self) -> None:
        rgb = sorted(_read_list(self.root, "rgb", self.problems))
        depth = sorted(_read_list(self.root, "depth", self.problems))
        if not rgb or not depth:
            raise DataError(f"{self.root}: no color or no depth images found")
        d_t = np.array([t for t, _ in depth], dtype=np.int64)
        used: set[int] = set()
        for t, name in rgb:
            j = int(np.searchsorted(d_t, t))
            cands = [k for k in (j - 1, j) if 0 <= k < len(d_t)]
            k = min(cands, key=lambda k: abs(int(d_t[k]) - t))
            if abs(int(d_t[k]) - t) > self._max_dt_ns or k in used:
                self.problems.add("unpaired_color", f"{name}: no depth image within tolerance")
                continue
            used.add(k)
            self._pairs.append((t, name, depth[k][1]))
        if not self._pairs:
            raise DataError(f"{self.root}: no color image has a depth image within tolerance")
        first = self._pairs[0][1]
        try:  # the size from the header: every frame must have it (checked before decoding)
            size = image_size(read_bounded(self.root / first, MAX_UNKNOWN_IMAGE_BYTES, "image"))
        except (OSError, ValueError) as err:
            raise DataError(f"{self.root / first}: unreadable image ({err})") from None
        if size is None or size[0] * size[1] > MAX_IMAGE_PIXELS or 0 in size:
            raise DataError(f"{self.root / first}: not a PNG or JPEG of a usable size")
        self._size = size

    def camera(self) -> CameraModel:
        self._require_open()
        w, h = self._size
        k = self._intrinsics
        if k is None:
            sx, sy = w / 640.0, h / 480.0  # TUM defaults scale with the image size
            k = IntrinsicsModel(
                width=w,
                height=h,
                fx=TUM_FR1["fx"] * sx,
                fy=TUM_FR1["fy"] * sy,
                cx=TUM_FR1["cx"] * sx,
                cy=TUM_FR1["cy"] * sy,
            )
        fps = self._fps
        if fps is None:
            ts = np.array([p[0] for p in self._pairs], dtype=np.int64)
            fps = 1e9 / float(np.median(np.diff(ts))) if len(ts) > 1 else 30.0
        try:
            return CameraModel(
                model="image folder",
                serial=str(self.root),
                fps=fps,
                color=k,
                depth=k,
                depth_scale_m=self._depth_scale_m,
                depth_registered=True,
                color_format="png",
            )
        except ValidationError as err:  # e.g. timestamps implying 1e-6 fps
            raise DataError(f"{self.root}: no usable camera model ({_describe(err)})") from None

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        while self._pos < len(self._pairs):
            i = self._pos
            self._pos += 1
            t, c_name, d_name = self._pairs[i]
            w, h = self._size
            images = read_rgbd(self.root, c_name, d_name, color_hw=(h, w), guard=self._guard)
            if isinstance(images, str):
                self.problems.add(images.kind, f"{c_name} / {d_name}: {images}; skipped")
                continue
            return Frame(i, t, images[0], images[1], device_t_ns=t)
        return None
