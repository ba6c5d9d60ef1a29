"""The one measuring stage: frames and their context in, one :class:`FrameRecord` per frame out.

process, batch, ``live --replay``, every live source, ``area --session`` and ``rig
measure-cloth`` run frames through :func:`measure_frames`; what differs between them is
only how the :class:`FrameContext` is fed: a recorded session replayed into its
:class:`~kerchief.stage.timeline.SessionTimeline`, or the same timeline fed live from the
camera and CAN. So the same frame gives the same row whichever way it arrives.

Per frame: the size is checked (once), depth is registered to the colour camera (once,
unless the session's depth is registered already), the segmenter turns the colour frame
into a :class:`~kerchief.segmentation.Segmentation` (mask, confidence, flags), the mask and
the registered depth give the pinhole area, the area over the cloth's unfolded area gives
the unfolding ratio; the context adds the wrist signals and the simulator's prediction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from kerchief.capture.problems import Problems
from kerchief.concurrency import Turns, ordered_map
from kerchief.errors import ConfigError
from kerchief.metrics.area import pinhole_area, unfolding_ratio
from kerchief.metrics.kernel_common import bbox
from kerchief.metrics.registration import needs_registration, register_depth_to_color
from kerchief.segmentation import Segmentation, Segmenter
from kerchief.segmentation.soft_edge import edge_coverage_boxed
from kerchief.stage.options import ProcessOptions, make_segmenter
from kerchief.types import METRICS_COLUMNS, Frame, FrameRecord, Intrinsics

REGISTERED = "depth_registered"  # Frame.flags mark: depth already in the colour grid


@dataclass(frozen=True)
class Calibration:
    """What measuring needs from the camera: both sensors' intrinsics (``depth_scale`` on the
    depth one), the depth-to-colour transform (None when stored depth is registered
    already), the cloth's fully unfolded area and the exposure-to-arrival latency."""

    color: Intrinsics
    depth: Intrinsics
    rotation: np.ndarray | None  # (3, 3), p_color = R p_depth + t
    translation_m: np.ndarray | None  # (3,)
    reference_area_m2: float
    latency_ns: int = 0

    @classmethod
    def from_manifest(cls, manifest: Any) -> Calibration:
        cam = manifest.camera
        color = cam.color_intrinsics()
        depth = cam.depth_intrinsics()
        registered = bool(getattr(cam, "depth_registered", False))
        rotation = translation = None
        if not registered:
            ext = cam.depth_to_color
            rotation = np.asarray(ext.rotation, dtype=float).reshape(3, 3)
            translation = np.asarray(ext.translation_m, dtype=float).reshape(3)
        return cls(
            color=color,
            depth=depth,
            rotation=rotation,
            translation_m=translation,
            reference_area_m2=float(manifest.handkerchief.unfolded_area_m2),
            latency_ns=int(round(float(cam.latency_ms) * 1e6)),
        )

    @property
    def needs_registration(self) -> bool:
        """True when depth pixels do not already sit on the colour pixels they measure."""
        if self.rotation is None:
            return False
        return needs_registration(self.depth, self.color, self.rotation, self.translation_m)

    @property
    def measuring(self) -> Intrinsics:
        """Intrinsics of the depth that is measured: the colour grid, the depth sensor's scale."""
        return replace(self.color, depth_scale=self.depth.depth_scale)

    def registered(self, frame: Frame, enabled: bool = True) -> Frame:
        """``frame`` with its depth in the colour camera's grid (unchanged when it is already
        there, or when ``enabled`` is False)."""
        if not enabled or frame.depth is None or REGISTERED in frame.flags:
            return frame
        if not self.needs_registration:
            return frame
        depth = register_depth_to_color(
            frame.depth, self.depth, self.color, self.rotation, self.translation_m
        )
        return replace(frame, depth=depth, flags=(*frame.flags, REGISTERED))

    def registered_if_sized(self, frame: Frame) -> Frame:
        """:meth:`registered` for a frame of the calibration's sizes; any other frame as it
        is (for registering as frames are read: :func:`checked_frames` names it)."""
        if not self.needs_registration or _size_problem(frame, self.color, self.depth):
            return frame
        return self.registered(frame)


class FrameContext(Protocol):
    """Where a frame's time and its wrist and simulator signals come from."""

    origin_ns: int | None  # time zero of ``t_s`` (None: the first frame's time)

    def time_ns(self, frame: Frame) -> int | None:
        """Exposure time on the host clock; None if the frame is not part of the session."""

    def signals(self, frame: Frame, t_ns: int) -> tuple[dict[str, float], list[str]]:
        """Metrics-table wrist columns at the frame (NaN where unknown) and the row flags
        that say why a value is missing."""

    def simulated(self, frame: Frame, t_ns: int) -> tuple[float, Any, Any] | None:
        """(predicted unfolding, particle positions, contact point) or None."""


def frame_values(
    frame: Frame, mask: np.ndarray, calibration: Calibration, area_form: str
) -> dict[str, Any]:
    """The measurement of one frame whose depth is registered: mask, area, unfolding."""
    k = calibration.measuring
    mask = np.asarray(mask, bool)
    box = bbox(mask.view(np.uint8))  # one scan for the soft edge and the area
    coverage, coverage_box = edge_coverage_boxed(frame.color, mask, box)
    area = pinhole_area(mask, frame.depth, k.fx, k.fy, k.depth_scale, cx=k.cx, cy=k.cy,
                        coverage=coverage, mask_box=box, coverage_box=coverage_box)  # fmt: skip
    chosen = area.area_m2_median if area_form == "median" else area.area_m2_per_pixel
    return {
        "frame_index": int(frame.index),
        "device_t_ns": int(frame.device_t_ns if frame.device_t_ns is not None else -1),
        "mask_px": int(area.mask_px),
        "median_depth_m": float(area.median_depth_m),
        "area_m2": float(area.area_m2_median),
        "area_m2_per_pixel": float(area.area_m2_per_pixel),
        "unfolding": float(unfolding_ratio(chosen, calibration.reference_area_m2)),
        "valid_depth_fraction": float(area.valid_depth_fraction),
        "flags": ";".join(area.flags),
    }


def _size_problem(frame: Frame, k: Intrinsics, depth_k: Intrinsics) -> str | None:
    color = getattr(frame.color, "shape", None)
    if color is None or len(color) != 3 or color[:2] != (k.height, k.width):
        return (
            f"frame {frame.index}: colour {color} is not the {k.width}x{k.height} of the intrinsics"
        )
    if frame.depth is not None:
        want = (depth_k.height, depth_k.width)
        if frame.depth.shape != want:
            return (
                f"frame {frame.index}: depth {frame.depth.shape} is not the "
                f"{depth_k.width}x{depth_k.height} of the depth intrinsics"
            )
    return None


def _belongs(
    frame: Frame, context: FrameContext, calibration: Calibration, depth_k: Intrinsics,
    problems: Problems | None,
) -> bool:  # fmt: skip
    """True for a frame of the context with the calibration's size (``depth_k``: the
    intrinsics its depth has unless it comes registered); a wrong size named in
    ``problems``."""
    if context.time_ns(frame) is None:
        return False
    registered = REGISTERED in frame.flags
    problem = _size_problem(frame, calibration.color, calibration.color if registered else depth_k)
    if problem is not None and problems is not None:
        problems.add("frame_size", problem)
    return problem is None


def _depth_intrinsics(calibration: Calibration) -> Intrinsics:
    """The intrinsics of a frame's depth as it arrives unregistered."""
    return calibration.depth if calibration.needs_registration else calibration.color


def checked_frames(
    frames: Iterable[Frame], context: FrameContext, calibration: Calibration,
    problems: Problems | None,
) -> Iterator[Frame]:  # fmt: skip
    """The frames that belong to the context and have the calibration's size (checked
    once, here); the others are skipped, a wrong size named in ``problems``."""
    depth_k = _depth_intrinsics(calibration)
    return (f for f in frames if _belongs(f, context, calibration, depth_k, problems))


def frame_row(
    result: Segmentation, measured: dict[str, Any], t_ns: int, origin_ns: int,
) -> dict[str, Any]:  # fmt: skip
    """The metrics-table row of one segmented frame (``measured``: its
    :func:`frame_values`), before the context's columns."""
    values: dict[str, Any] = dict.fromkeys(METRICS_COLUMNS, math.nan)
    values.update(measured)
    values.update(seg_confidence=float(result.confidence), seg_flags=str(result.flags))
    values.update(t_ns=int(t_ns), t_s=(int(t_ns) - int(origin_ns)) * 1e-9)
    return values


FrameLoad = Callable[[], tuple[Frame | None, list[tuple[str, str]]]]
"""A frame still to decode (:func:`kerchief.stage.prepare.frame_loads`): the frame (None:
unusable) and the problems found reading it, (kind, message), added to the stage's
``problems`` in frame order."""

# Each frame's whole way through the stage on one worker (decode, registration, then in
# frame order the segmenter and the wrist replay, then the area): its ~2 MB of images stay
# in that core's cache instead of crossing to threads of each stage, and no stage is one
# thread's serial work. Two workers on two cores, four frames in flight.
FRAME_WORKERS = 2


def measure_frames(
    frames: Iterable[Frame | FrameLoad],
    context: FrameContext,
    calibration: Calibration,
    options: ProcessOptions,
    *,
    segmenter: Segmenter | None = None,
    num_frames: int | None = None,
    problems: Problems | None = None,
    on_frame: Callable[[int], None] | None = None,
    workers: int = FRAME_WORKERS,
) -> Iterator[FrameRecord]:
    """Check, register, segment and measure ``frames``, yielding one record per frame in
    order: the size checked once (a wrong one named in ``problems``, the frame skipped),
    depth registered once per frame, the segmenter (each result carries its frame), area
    and unfolding (:func:`frame_values`), the context's columns.

    ``workers`` > 0 (a recorded session: reading ahead): each frame goes the whole way on
    one of ``workers`` threads, the segmenter and the context taking the frames in order
    (:class:`~kerchief.concurrency.Turns`); ``frames`` may be :data:`FrameLoad` calls,
    decoded by those threads. 0 (live, no read-ahead): each frame as it is asked for, its
    area in a thread beside the context's columns (the context may wait there for the
    frame's CAN samples).

    ``segmenter``: a pre-built one (a Ray actor keeps a loaded model across sessions);
    default: one from ``options``. It is stepped a frame at a time: it must yield each
    frame's result before it reads the next frame (every kerchief segmenter does).
    """
    if segmenter is None:
        segmenter = make_segmenter(options, num_frames, depth_scale_m=calibration.depth.depth_scale)
    if workers:
        yield from _side_by_side(frames, context, calibration, options, segmenter, problems,
                                 on_frame, workers)  # fmt: skip
        return
    checked = checked_frames(frames, context, calibration, problems)  # type: ignore[arg-type]
    registered = (calibration.registered(f, options.register_depth) for f in checked)
    origin = context.origin_ns
    segmented = segmenter.segment(registered, options.prompt())
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kerchief-measure") as pool:
        for n, result in enumerate(segmented, 1):
            area = pool.submit(frame_values, result.frame, result.mask, calibration,
                               options.area_form)  # fmt: skip
            # the context's columns while the area is computed in its thread
            values = _context_values(context, result.frame, options.simulate)
            origin = values[0] if origin is None else origin
            record = _record(result, area.result(), values, origin)
            if on_frame is not None:
                on_frame(n)
            yield record


ContextValues = tuple[int, dict[str, float], list[str], Any]  # t_ns, signals, flags, sim


def _context_values(context: FrameContext, frame: Frame, simulate: bool) -> ContextValues:
    t_ns = int(context.time_ns(frame))  # type: ignore[arg-type]  # checked_frames kept it
    signals, flags = context.signals(frame, t_ns)
    return t_ns, signals, flags, context.simulated(frame, t_ns) if simulate else None


def _record(
    result: Segmentation, area_values: dict[str, Any], context_values: ContextValues,
    origin_ns: int,
) -> FrameRecord:  # fmt: skip
    """One frame's record: its :func:`frame_row` and the context's columns."""
    t_ns, signals, flags, sim = context_values
    values = frame_row(result, area_values, t_ns, origin_ns)
    values.update(signals)
    if flags:
        values["flags"] = ";".join([f for f in values["flags"].split(";") if f] + flags)
    record = FrameRecord(result.frame, values, mask=result.mask)
    if sim is not None:
        values["sim_unfolding"], record.sim_positions_m, record.contact_m = sim
    return record


class _Stepped:
    """``segmenter.segment`` stepped one frame at a time, from whichever thread holds the
    turn: its stream is a one-frame slot, filled before each step."""

    def __init__(self, segmenter: Segmenter, prompt: Any) -> None:
        self._slot: list[Frame] = []
        self._ended = False
        self._name = type(segmenter).__name__
        self._results = segmenter.segment(self._stream(), prompt)

    def _stream(self) -> Iterator[Frame]:
        while not self._ended:
            if not self._slot:
                raise ConfigError(
                    f"{self._name} read a frame before yielding the last one's result: the "
                    "stage steps segmenters a frame at a time"
                )
            yield self._slot.pop()

    def __call__(self, frame: Frame) -> Segmentation:
        self._slot.append(frame)
        return next(self._results)

    def finish(self) -> None:
        """The stream's end: the segmenter finishes as after its last frame."""
        self._ended = True
        for _ in self._results:
            raise ConfigError(f"{self._name} yielded a result for no frame")

    def close(self) -> None:
        self._results.close()


def _side_by_side(
    frames: Iterable[Frame | FrameLoad], context: FrameContext, calibration: Calibration,
    options: ProcessOptions, segmenter: Segmenter, problems: Problems | None,
    on_frame: Callable[[int], None] | None, workers: int,
) -> Iterator[FrameRecord]:  # fmt: skip
    """:func:`measure_frames` with ``workers`` threads, each taking a frame the whole way."""
    register = options.register_depth and calibration.needs_registration
    depth_k = _depth_intrinsics(calibration)
    stepped = _Stepped(segmenter, options.prompt())
    turns = Turns()

    def one_frame(item: tuple[int, Frame | FrameLoad]) -> tuple | None:
        k, given = item
        failed: BaseException | None = None
        frame, found = None, []
        try:
            frame, found = (given, []) if isinstance(given, Frame) else given()
            if frame is not None and register:
                frame = calibration.registered_if_sized(frame)
        except BaseException as exc:  # noqa: BLE001 - raised in the frame's turn, in order
            failed = exc
        with turns.turn(k):  # in frame order: problems, size, segmenter, context
            if failed is not None:
                raise failed
            if problems is not None:
                for kind, message in found:
                    problems.add(kind, message)
            if frame is None or not _belongs(frame, context, calibration, depth_k, problems):
                return None
            result = stepped(frame)
            values = _context_values(context, frame, options.simulate)
        area = frame_values(result.frame, result.mask, calibration, options.area_form)
        return result, area, values

    done = ordered_map(one_frame, enumerate(frames), workers, name="kerchief-frame", feeder=True)
    origin = context.origin_ns
    n = 0
    try:
        for got in done:
            if got is None:
                continue
            result, area, values = got
            origin = values[0] if origin is None else origin
            record = _record(result, area, values, origin)
            n += 1
            if on_frame is not None:
                on_frame(n)
            yield record
        stepped.finish()
    finally:
        turns.end("the stage stopped")
        done.close()  # waits for the frames in flight (their turns raise TurnsEnded)
        stepped.close()
