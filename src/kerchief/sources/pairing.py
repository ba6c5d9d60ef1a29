"""Colour and depth frames paired by timestamp, from two streams of any frame rates.

Frames of the two streams arrive in roughly time order (a recording plays them in the
order they were written). The *anchor* is the slower stream (depth when the rates are
equal): each anchor frame takes the other stream's frame nearest to it in time, if that
frame lies within the tolerance and has not been used; frames of the faster stream that
no anchor takes, and anchor frames with nothing near, are skipped and counted as named
problems (``unpaired_color``, ``unpaired_depth``), as are frames whose timestamp does not
advance within their own stream (``duplicate_frame``, ``non_monotonic_timestamp``).

The default tolerance is half the slower stream's period: two streams sampled at the
slower rate can then never pair one frame twice, and a stream that lags by more than half
a frame is not mistaken for being in step.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from kerchief.capture.problems import Problems
from kerchief.errors import ConfigError

COLOR, DEPTH = "color", "depth"
MAX_PAIR_GAP_FLAG = "--max-pair-gap-ms"


def default_pair_tolerance_ms(color_fps: float, depth_fps: float) -> float:
    """Half the slower stream's period, in ms."""
    slower = min(float(color_fps), float(depth_fps))
    if not (math.isfinite(slower) and slower > 0):
        raise ConfigError(f"stream frame rates must be positive, got {color_fps}, {depth_fps}")
    return 500.0 / slower


def pair_tolerance_ms(color_fps: float, depth_fps: float, max_pair_gap_ms: float | None) -> float:
    """``max_pair_gap_ms`` if given (checked), else the default for these rates."""
    if max_pair_gap_ms is None:
        return default_pair_tolerance_ms(color_fps, depth_fps)
    if not (math.isfinite(max_pair_gap_ms) and max_pair_gap_ms > 0):
        raise ConfigError(f"{MAX_PAIR_GAP_FLAG} must be a positive number, got {max_pair_gap_ms}")
    return float(max_pair_gap_ms)


@dataclass
class _Item:
    t_ms: float
    number: int
    payload: Any


class StreamPairer:
    """Push frames of either stream, take finished pairs with :meth:`pop`."""

    def __init__(
        self,
        tolerance_ms: float,
        color_fps: float,
        depth_fps: float,
        problems: Problems | None = None,
        source: str = "recording",
    ) -> None:
        self.tolerance_ms = float(tolerance_ms)
        self.anchor = COLOR if float(color_fps) < float(depth_fps) else DEPTH
        self.other = DEPTH if self.anchor == COLOR else COLOR
        self.problems = problems if problems is not None else Problems()
        self.source = source
        self.counts = {COLOR: 0, DEPTH: 0}
        self.pairs = 0
        self.nearest_gap_ms = math.inf
        self._buf: dict[str, deque[_Item]] = {COLOR: deque(), DEPTH: deque()}
        self._last: dict[str, _Item | None] = {COLOR: None, DEPTH: None}
        self._ended = False

    def push(self, stream: str, t_ms: float, number: int, payload: Any) -> None:
        """Add one frame of ``stream`` (``"color"`` or ``"depth"``)."""
        self.counts[stream] += 1
        last = self._last[stream]
        if last is not None and t_ms <= last.t_ms:
            kind = "duplicate_frame" if t_ms == last.t_ms else "non_monotonic_timestamp"
            self.problems.add(
                kind,
                f"{self.source}: {stream} frame {number} at {t_ms:.3f} ms does not follow "
                f"frame {last.number} at {last.t_ms:.3f} ms; skipped",
            )
            return
        other_last = self._last[DEPTH if stream == COLOR else COLOR]
        if other_last is not None:
            self.nearest_gap_ms = min(self.nearest_gap_ms, abs(t_ms - other_last.t_ms))
        item = _Item(float(t_ms), int(number), payload)
        self._last[stream] = item
        self._buf[stream].append(item)

    def end(self) -> None:
        """No more frames will come: what is left can be decided."""
        self._ended = True

    def _skip(self, stream: str, item: _Item, why: str) -> None:
        self.problems.add(
            f"unpaired_{stream}",
            f"{self.source}: {stream} frame {item.number} at {item.t_ms:.3f} ms {why}",
        )

    def pop(self) -> tuple[Any, Any, float, float] | None:
        """Next (colour payload, depth payload, colour t_ms, depth t_ms), None if none is ready."""
        tol = self.tolerance_ms
        anchors, others = self._buf[self.anchor], self._buf[self.other]
        while anchors:
            a = anchors[0]
            while others and others[0].t_ms < a.t_ms - tol:
                self._skip(self.other, others.popleft(), "has no partner within tolerance")
            if not self._ended and not (others and others[-1].t_ms > a.t_ms + tol):
                return None  # a nearer partner may still come
            anchors.popleft()
            near = [o for o in others if abs(o.t_ms - a.t_ms) <= tol]
            if not near:
                self._skip(self.anchor, a, f"has no unused {self.other} frame within {tol:.1f} ms")
                continue
            best = min(near, key=lambda o: abs(o.t_ms - a.t_ms))
            while others[0] is not best:
                self._skip(self.other, others.popleft(), "lost to a nearer frame")
            others.popleft()
            self.pairs += 1
            c, d = (a, best) if self.anchor == COLOR else (best, a)
            return c.payload, d.payload, c.t_ms, d.t_ms
        if self._ended:
            while others:
                self._skip(self.other, others.popleft(), "has no partner (end of stream)")
        return None

    def no_pair_message(self) -> str:
        """One line: why this source gave no pair at all."""
        head = (
            f"{self.source}: no colour/depth frame pair: {self.counts[COLOR]} colour and "
            f"{self.counts[DEPTH]} depth frames"
        )
        if not math.isfinite(self.nearest_gap_ms):
            return f"{head}, so nothing to pair (tolerance {self.tolerance_ms:.1f} ms)"
        return (
            f"{head}, the nearest colour/depth gap is {self.nearest_gap_ms:.1f} ms against a "
            f"tolerance of {self.tolerance_ms:.1f} ms; widen it with {MAX_PAIR_GAP_FLAG}"
        )
