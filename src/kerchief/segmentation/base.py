"""The segmenter interface: a frame stream in, one boolean mask per frame out, lazily.

A segmenter never holds more than a few frames: it consumes an iterator of
:class:`kerchief.types.Frame` and yields masks as it goes, so a session of any length
streams through in bounded memory. An optional :class:`Prompt` (points and/or a box in
the first frame's pixel coordinates) says which object is the cloth; without one the
segmenter finds it by itself.

Each mask comes as a :class:`Segmentation`: the frame it belongs to, the mask, how much
the segmenter trusts it (``confidence``, 0..1) and its ``flags`` (";"-joined words such as
``empty``, ``area_jump``, ``border``, ``reinit``), for the metrics table.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from kerchief.errors import ConfigError
from kerchief.types import Frame


@dataclass(frozen=True)
class Prompt:
    """First-frame prompt in pixels: ``points_xy`` (N, 2) with ``point_labels`` (1 = cloth,
    0 = not cloth) and/or ``box_xyxy`` (x0, y0, x1, y1), x to the right, y down."""

    points_xy: tuple[tuple[float, float], ...] = ()
    point_labels: tuple[int, ...] = ()
    box_xyxy: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        if len(self.points_xy) != len(self.point_labels):
            raise ConfigError(
                f"prompt has {len(self.points_xy)} points but {len(self.point_labels)} labels"
            )
        if any(label not in (0, 1) for label in self.point_labels):
            raise ConfigError(f"prompt point labels must be 0 or 1, got {self.point_labels}")
        if self.box_xyxy is not None:
            x0, y0, x1, y1 = self.box_xyxy
            if not all(math.isfinite(v) for v in self.box_xyxy) or x1 <= x0 or y1 <= y0:
                raise ConfigError(
                    f"prompt box must satisfy x0 < x1 and y0 < y1, got {self.box_xyxy}"
                )
        if not self.points_xy and self.box_xyxy is None:
            raise ConfigError("a prompt needs at least one point or a box")

    def check_inside(self, width: int, height: int) -> None:
        """Raise a ConfigError unless every point and the whole box lie in a ``width`` x
        ``height`` frame (pixels 0..width-1, 0..height-1; a box may end at width/height)."""
        for x, y in self.points_xy:
            if not (0 <= x < width and 0 <= y < height):
                raise ConfigError(
                    f"prompt point {_fmt((x, y))} is outside the {width}x{height} frame "
                    f"(x must be in 0..{width - 1}, y in 0..{height - 1})"
                )
        if self.box_xyxy is not None:
            x0, y0, x1, y1 = self.box_xyxy
            if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
                raise ConfigError(
                    f"prompt box {_fmt(self.box_xyxy)} reaches outside the {width}x{height} frame "
                    f"(need 0 <= x0 < x1 <= {width} and 0 <= y0 < y1 <= {height})"
                )

    @classmethod
    def from_mask(cls, mask: np.ndarray, n_points: int = 3) -> Prompt | None:
        """A box around ``mask`` and up to ``n_points`` positive points deepest inside it
        (maxima of the distance to the background, each at least its own depth away from
        the ones before); None for an empty mask."""
        import cv2

        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            return None
        box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
        dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        points: list[tuple[float, float]] = []
        for _ in range(n_points):
            y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
            depth = float(dist[y, x])
            if depth <= 0:
                break
            points.append((float(x), float(y)))
            cv2.circle(dist, (int(x), int(y)), max(1, int(round(depth))), 0.0, -1)
        return cls(points_xy=tuple(points), point_labels=(1,) * len(points), box_xyxy=box)

    @property
    def positive_points(self) -> list[tuple[int, int]]:
        return self._points(1)

    @property
    def negative_points(self) -> list[tuple[int, int]]:
        return self._points(0)

    def _points(self, want: int) -> list[tuple[int, int]]:
        return [
            (int(x), int(y))
            for (x, y), label in zip(self.points_xy, self.point_labels, strict=True)
            if label == want
        ]


def _fmt(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


def _numbers(text: str, n: int) -> tuple[float, ...] | None:
    try:
        values = tuple(float(p.strip()) for p in str(text).split(","))
    except ValueError:
        return None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        return None
    return values


def parse_box(text: str) -> Prompt:
    """``"x0,y0,x1,y1"`` (pixels) -> a box prompt; a clear error for anything else."""
    values = _numbers(text, 4)
    if values is None:
        raise ConfigError(f"--prompt-box must be four numbers x0,y0,x1,y1 in pixels, got {text!r}")
    return Prompt(box_xyxy=values)  # type: ignore[arg-type]


def parse_point(text: str, what: str = "--prompt-point") -> tuple[float, float]:
    """``"x,y"`` (pixels) -> (x, y); a clear error for anything else."""
    values = _numbers(text, 2)
    if values is None:
        raise ConfigError(f"{what} must be two numbers x,y in pixels, got {text!r}")
    return values  # type: ignore[return-value]


def check_frame(frame: Frame) -> tuple[int, int]:
    """Validate a frame's arrays; returns (height, width)."""
    color = frame.color
    if not isinstance(color, np.ndarray) or color.ndim != 3 or color.shape[2] != 3:
        shape = getattr(color, "shape", None)
        raise ConfigError(f"frame {frame.index}: color must be (H, W, 3), got {shape}")
    if color.dtype != np.uint8:
        raise ConfigError(f"frame {frame.index}: color must be uint8, got {color.dtype}")
    if frame.depth is not None and frame.depth.shape != color.shape[:2]:
        raise ConfigError(
            f"frame {frame.index}: depth {frame.depth.shape} and color {color.shape[:2]} differ"
        )
    return color.shape[0], color.shape[1]


@dataclass(frozen=True)
class Segmentation:
    """One frame's segmentation: the frame, its mask (bool (H, W)), the segmenter's
    confidence in it (0..1; NaN: no estimate) and its ";"-joined flags."""

    frame: Frame
    mask: np.ndarray
    confidence: float = math.nan
    flags: str = ""


class Segmenter(abc.ABC):
    """Turns a frame stream into a stream of :class:`Segmentation`, one per frame, in order."""

    name: str = "segmenter"

    @abc.abstractmethod
    def segment(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[Segmentation]:
        """Yield one result per frame as frames arrive; ``prompt`` applies to the first."""

    def describe(self) -> dict[str, object]:
        """Parameters worth recording beside the masks (JSON-able)."""
        return {"segmenter": self.name}


class GivenMask(Segmenter):
    """A user's own mask (``kerchief area --session --mask``) as the segmentation of the
    one frame it was drawn on; a mask of another size is refused."""

    name = "given"

    def __init__(self, mask: np.ndarray) -> None:
        self.mask = np.asarray(mask, dtype=bool)

    def segment(
        self, frames: Iterable[Frame], prompt: Prompt | None = None
    ) -> Iterator[Segmentation]:
        for frame in frames:
            h, w = frame.color.shape[:2]
            if self.mask.shape != (h, w):
                raise ConfigError(
                    f"mask is {self.mask.shape[1]}x{self.mask.shape[0]} but the colour image is "
                    f"{w}x{h}; draw it on the colour frame"
                )
            yield Segmentation(frame, self.mask, 1.0, "" if self.mask.any() else "empty")
