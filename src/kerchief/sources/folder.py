"""Image folders in the TUM RGB-D layout: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``.

Each list file has lines ``timestamp filename`` (seconds, ``#`` comments). Without list
files, images are paired by sorted order and file names must be timestamps in seconds
(as TUM names them). Color and depth are associated by nearest timestamp within
``max_dt_s`` (TUM's associate.py uses 0.02 s). TUM depth PNGs hold 5000 units per metre
and are registered to the colour camera already (one set of intrinsics for both), so the
manifest says ``depth_registered``.

Another camera is described by a :class:`FolderCalibration` (``kerchief import folder
--fx --fy --cx --cy --depth-scale``, or ``--calibration FILE``): the colour intrinsics at
the images' size, metres per depth unit, and, for depth that is not registered to the
colour images, the depth camera's own intrinsics and the depth-to-colour transform. A
calibration file is JSON::

    {"color": {"fx": 615.0, "fy": 615.0, "cx": 320.0, "cy": 240.0},
     "depth_scale_m": 0.001,
     "depth": {"fx": 385.0, "fy": 385.0, "cx": 320.0, "cy": 240.0},
     "depth_to_color": {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                        "translation_m": [0.015, 0, 0]}}

(``color`` may also be given as top-level ``fx`` ... ``cy``; ``depth`` and
``depth_to_color`` are optional and mean "not registered" when present.)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from kerchief.capture.manifest import CameraModel, ExtrinsicsModel, IntrinsicsModel, _describe
from kerchief.capture.problems import Problems
from kerchief.capture.session_reader import read_rgbd
from kerchief.errors import ConfigError, DataError
from kerchief.fileio.safe_io import (
    MAX_IMAGE_PIXELS,
    MAX_UNKNOWN_IMAGE_BYTES,
    PathGuard,
    escaped,
    image_size,
    parse_json,
    read_bounded,
    read_input,
)
from kerchief.sources.base import FrameSource
from kerchief.types import Frame

TUM_DEPTH_SCALE_M = 1.0 / 5000.0
# TUM "freiburg1" defaults, used only when the caller gives no intrinsics
TUM_FR1 = dict(fx=517.3, fy=516.5, cx=318.6, cy=255.3)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_PINHOLE = ("fx", "fy", "cx", "cy")
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


@dataclass(frozen=True)
class FolderCalibration:
    """How the camera behind an image folder maps pixels to metres (module docstring).
    ``color``/``depth``: (fx, fy, cx, cy) in pixels at the images' own size; ``depth`` None:
    depth is registered to colour (one set of intrinsics)."""

    color: tuple[float, float, float, float]
    depth_scale_m: float = TUM_DEPTH_SCALE_M
    depth: tuple[float, float, float, float] | None = None
    depth_to_color: ExtrinsicsModel | None = None

    def __post_init__(self) -> None:
        for name, k in (("colour", self.color), ("depth", self.depth)):
            if k is None:
                continue
            if len(k) != 4 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in k):
                raise ConfigError(f"{name} intrinsics must be four numbers fx, fy, cx, cy")
            if not (k[0] > 0 and k[1] > 0):
                raise ConfigError(f"{name} focal lengths fx, fy must be > 0 pixels, got {k[:2]}")
        d = self.depth_scale_m
        if not (isinstance(d, (int, float)) and math.isfinite(d) and 0 < d <= 1):
            raise ConfigError(f"depth scale must be in (0, 1] metres per unit, got {d!r}")

    @property
    def registered(self) -> bool:
        return self.depth is None and self.depth_to_color is None


def _pinhole(block: object, where: str) -> tuple[float, float, float, float]:
    if not isinstance(block, dict) or set(block) != set(_PINHOLE):
        keys = sorted(block) if isinstance(block, dict) else type(block).__name__
        raise ConfigError(f"{where} must have exactly the keys fx, fy, cx, cy, got {keys}")
    values = tuple(block[k] for k in _PINHOLE)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise ConfigError(f"{where}: fx, fy, cx, cy must be numbers, got {values}")
    return values  # type: ignore[return-value]


def load_calibration(path: str | os.PathLike) -> FolderCalibration:
    """A :class:`FolderCalibration` from a JSON file; ConfigError for anything else."""
    path = Path(path)
    data = parse_json(
        read_input(path, "calibration file"), f"calibration file {escaped(str(path))}"
    )
    if not isinstance(data, dict):
        raise ConfigError(f"calibration file {path} must hold a JSON object")
    known = {"color", "depth", "depth_scale_m", "depth_to_color", *_PINHOLE}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(
            f"calibration file {path}: unknown keys {unknown} (known: {sorted(known)})"
        )
    if "color" in data:
        if set(_PINHOLE) & set(data):
            raise ConfigError(f"calibration file {path}: give colour fx..cy once, not twice")
        color = _pinhole(data["color"], f"{path}: color")
    else:
        color = _pinhole({k: data[k] for k in _PINHOLE if k in data}, f"{path}")
    depth = _pinhole(data["depth"], f"{path}: depth") if "depth" in data else None
    extrinsics = None
    if "depth_to_color" in data:
        try:
            extrinsics = ExtrinsicsModel.model_validate(data["depth_to_color"])
        except ValidationError as err:
            raise ConfigError(f"{path}: depth_to_color: {_describe(err)}") from None
    return FolderCalibration(color, data.get("depth_scale_m", TUM_DEPTH_SCALE_M), depth, extrinsics)


def seconds_to_ns(text: str) -> int:
    """Exact decimal seconds -> integer ns (no float rounding for 10-digit epoch times)."""
    text = text.strip()
    whole, _, frac = text.partition(".")
    if not (whole.lstrip("-").isdigit() and (frac == "" or frac.isdigit())):
        raise ValueError(f"not a timestamp: {text!r}")
    return int(whole) * 1_000_000_000 + int((frac + "000000000")[:9]) * (
        -1 if whole.startswith("-") else 1
    )


def _read_list(root: Path, sub: str, problems: Problems, guard: PathGuard) -> list[tuple[int, str]]:
    listing = root / f"{sub}.txt"
    entries: list[tuple[int, str]] = []
    if listing.exists() or listing.is_symlink():
        refused = guard.problem(listing.name)
        if refused:
            raise DataError(f"{escaped(str(root))}: {escaped(refused)}; refused")
        text = read_input(listing, "image list").decode("utf-8", "replace")
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            parts = line.split()
            try:
                t_ns = seconds_to_ns(parts[0])
                name = parts[1]
            except (ValueError, IndexError):
                problems.add("malformed_list_line", f"{listing.name} line {n}: {line!r}; skipped")
                continue
            if not INT64_MIN <= t_ns <= INT64_MAX:
                problems.add(
                    "malformed_list_line", f"{listing.name} line {n}: time beyond int64 ns; skipped"
                )
                continue
            outside = guard.problem(name)
            if outside:  # refused before anything under that name is opened
                problems.add("path_outside", f"{listing.name} line {n}: {outside}; skipped")
                continue
            entries.append((t_ns, name))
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
        calibration: FolderCalibration | None = None,
    ) -> None:
        super().__init__()
        if calibration is not None and intrinsics is not None:
            raise ConfigError("give intrinsics or a calibration, not both")
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"{self.root}: image folder not found")
        self._guard = PathGuard(self.root)
        self.problems = Problems()
        self._intrinsics = intrinsics
        self._calibration = calibration
        self._depth_scale_m = calibration.depth_scale_m if calibration else depth_scale_m
        self._fps = fps
        self._max_dt_ns = int(max_dt_s * 1e9)
        self._pairs: list[tuple[int, str, str]] = []
        self._pos = 0
        self._size: tuple[int, int] | None = None
        self._depth_size: tuple[int, int] | None = None

    def _open(self) -> None:
        rgb = sorted(_read_list(self.root, "rgb", self.problems, self._guard))
        depth = sorted(_read_list(self.root, "depth", self.problems, self._guard))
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
        # sizes from the headers: every frame must have them (checked before decoding)
        self._size = self._header_size(self._pairs[0][1])
        self._depth_size = self._header_size(self._pairs[0][2], depth=True)
        registered = self._calibration is None or self._calibration.depth is None
        if registered and self._depth_size != self._size:
            (w, h), (dw, dh) = self._size, self._depth_size
            raise DataError(
                f"{self.root}: depth images are {dw}x{dh} but colour images {w}x{h}: depth "
                "is not registered to colour; give the depth camera's intrinsics and the "
                "depth-to-colour transform in a calibration file (--calibration)"
            )

    def _header_size(self, name: str, depth: bool = False) -> tuple[int, int]:
        shown = escaped(str(self.root / name))
        refused = self._guard.problem(name)
        if refused:
            raise DataError(f"{escaped(str(self.root))}: {escaped(refused)}; refused")
        try:
            data = read_bounded(self.root / name, MAX_UNKNOWN_IMAGE_BYTES, "image")
        except (OSError, ValueError) as err:
            raise DataError(f"{shown}: unreadable image ({err})") from None
        size = image_size(data)
        if size is None or size[0] * size[1] > MAX_IMAGE_PIXELS or 0 in size:
            raise DataError(f"{shown}: not a PNG or JPEG of a usable size")
        if depth and not (data.startswith(b"\x89PNG") and data[24:26] == b"\x10\x00"):
            raise DataError(
                f"{shown}: depth images must be 16-bit greyscale PNGs (depth in units of "
                "--depth-scale); this one is not (8-bit or colour depth holds no usable range)"
            )
        return size

    def camera(self) -> CameraModel:
        self._require_open()
        w, h = self._size
        k = self._intrinsics
        cal = self._calibration
        depth_k = None
        if cal is not None:
            k = IntrinsicsModel(width=w, height=h, **dict(zip(_PINHOLE, cal.color, strict=True)))
            if cal.depth is not None:
                dw, dh = self._depth_size
                depth_k = IntrinsicsModel(
                    width=dw, height=dh, **dict(zip(_PINHOLE, cal.depth, strict=True))
                )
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
                depth=depth_k or k,
                depth_scale_m=self._depth_scale_m,
                depth_to_color=(cal.depth_to_color if cal else None) or ExtrinsicsModel(),
                depth_registered=cal is None or cal.registered,
                color_format="png",
            )
        except ValidationError as err:  # e.g. timestamps implying 1e-6 fps
            raise DataError(f"{self.root}: no usable camera model ({_describe(err)})") from None

    def _read_next(self, timeout_s: float | None) -> Frame | None:
        while self._pos < len(self._pairs):
            i = self._pos
            self._pos += 1
            t, c_name, d_name = self._pairs[i]
            (w, h), (dw, dh) = self._size, self._depth_size
            images = read_rgbd(
                self.root, c_name, d_name, color_hw=(h, w), depth_hw=(dh, dw), guard=self._guard
            )
            if isinstance(images, str):
                self.problems.add(images.kind, f"{c_name} / {d_name}: {images}; skipped")
                continue
            return Frame(i, t, images[0], images[1], device_t_ns=t)
        return None
