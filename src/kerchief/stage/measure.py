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

import itertools
import math
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from kerchief.capture.problems import Problems
from kerchief.concurrency import ordered_map
from kerchief.metrics.area import pinhole_area, unfolding_ratio
from kerchief.metrics.kernel_common import bbox
from kerchief.metrics.registration import needs_registration, register_depth_to_color
from kerchief.segmentation import Segmentation, Segmenter
from kerchief.segmentation.soft_edge import edge_coverage_boxed
from kerchief.stage.options import ProcessOptions, make_segmenter
from kerchief.types import METRICS_COLUMNS, Frame, FrameRecord, Intrinsics

REGISTERED = "depth_registered"  # Frame.flags mark: depth already in the colour grid
# With read-ahead, frames measured side by side behind the segmenter: one thread's ~5 ms a
# frame would be a serial stage of its own, slowed by every other thread sharing its core
MEASURE_WORKERS = 2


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


def registered_in_order(
    frames: Iterable[Frame], calibration: Calibration, enabled: bool, workers: int = 2
) -> Iterator[Frame]:
    """``frames`` registered as they are read, in order, by ``workers`` threads (the compiled
    registration releases the GIL, so it runs beside decoding and segmenting on the other
    cores); ``workers`` 0 registers each frame as it is asked for (live: no read-ahead).
    At most ``2 * workers`` frames are in flight. Frames that come registered (the first
    one says: a recorded session's decoding threads register as they decode) pass on the
    caller, any that do not registered there."""
    if not (enabled and calibration.needs_registration):
        yield from frames
        return
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        return
    frames = itertools.chain([first], frames)
    if workers == 0 or REGISTERED in first.flags:
        for frame in frames:
            yield calibration.registered(frame)
        return
    yield from ordered_map(calibration.registered, frames, workers, name="kerchief-register")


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


def checked_frames(
    frames: Iterable[Frame], context: FrameContext, calibration: Calibration,
    problems: Problems | None,
) -> Iterator[Frame]:  # fmt: skip
    """The frames that belong to the context and have the calibration's size (checked
    once, here); the others are skipped, a wrong size named in ``problems``."""
    depth_k = calibration.depth if calibration.needs_registration else calibration.color
    for frame in frames:
        if context.time_ns(frame) is None:
            continue
        registered = REGISTERED in frame.flags
        problem = _size_problem(
            frame, calibration.color, calibration.color if registered else depth_k
        )
        if problem is not None:
            if problems is not None:
                problems.add("frame_size", problem)
            continue
        yield frame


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


def measure_frames(
    frames: Iterable[Frame],
    context: FrameContext,
    calibration: Calibration,
    options: ProcessOptions,
    *,
    segmenter: Segmenter | None = None,
    num_frames: int | None = None,
    problems: Problems | None = None,
    on_frame: Callable[[int], None] | None = None,
    register_workers: int = 2,
) -> Iterator[FrameRecord]:
    """Check, register, segment and measure ``frames``, yielding one record per frame in
    order: :func:`checked_frames` (size checked once) -> :func:`registered_in_order`
    (registration once per frame, ``register_workers`` threads ahead) -> the segmenter
    (each result carries its frame) -> area and unfolding (in threads, behind the
    segmenter, or with ``register_workers`` 0 (live, no read-ahead) in one beside the
    context's columns) -> the context's columns.

    ``segmenter``: a pre-built one (a Ray actor keeps a loaded model across sessions);
    default: one from ``options``.
    """
    if segmenter is None:
        segmenter = make_segmenter(options, num_frames, depth_scale_m=calibration.depth.depth_scale)
    checked = checked_frames(frames, context, calibration, problems)
    checked, context_of = _with_context(checked, context, options.simulate, register_workers)
    registered = registered_in_order(checked, calibration, options.register_depth, register_workers)
    origin = context.origin_ns
    segmented = segmenter.segment(registered, options.prompt())

    def area_of(result: Segmentation) -> dict[str, Any]:
        return frame_values(result.frame, result.mask, calibration, options.area_form)

    for n, (result, area_values) in enumerate(_measured(segmented, area_of, register_workers), 1):
        frame = result.frame
        # the context's columns while the area may still be computed in its thread
        t_ns, signals, flags, sim = context_of(frame)
        origin = t_ns if origin is None else origin
        values = frame_row(result, area_values(), t_ns, origin)
        values.update(signals)
        if flags:
            values["flags"] = ";".join([f for f in values["flags"].split(";") if f] + flags)
        record = FrameRecord(frame, values, mask=result.mask)
        if sim is not None:
            values["sim_unfolding"], record.sim_positions_m, record.contact_m = sim
        if on_frame is not None:
            on_frame(n)
        yield record


ContextValues = tuple[int, dict[str, float], list[str], Any]  # t_ns, signals, flags, sim


def _context_values(context: FrameContext, frame: Frame, simulate: bool) -> ContextValues:
    t_ns = int(context.time_ns(frame))  # type: ignore[arg-type]  # checked_frames kept it
    signals, flags = context.signals(frame, t_ns)
    return t_ns, signals, flags, context.simulated(frame, t_ns) if simulate else None


def _with_context(
    frames: Iterator[Frame], context: FrameContext, simulate: bool, read_ahead: int
) -> tuple[Iterator[Frame], Callable[[Frame], ContextValues]]:
    """``frames`` and a call giving a frame's context values (time, wrist signals and flags,
    simulator prediction). With ``read_ahead`` (a recorded session: the context needs only
    the frame's time) they are computed in a thread of their own as frames pass, in frame
    order, so the wrist replay and the simulator run beside registration and segmentation
    instead of after them on the calling thread; without (live), on the caller when asked,
    after the segmenter (the context may wait there for the frame's CAN samples)."""
    if not read_ahead:
        return frames, lambda frame: _context_values(context, frame, simulate)
    ready: dict[int, ContextValues] = {}

    def with_values(frame: Frame) -> tuple[Frame, ContextValues]:
        return frame, _context_values(context, frame, simulate)

    def passed() -> Iterator[Frame]:
        # one worker: the context sees the frames one by one, in order, as before
        for frame, values in ordered_map(with_values, frames, 1, ahead=4, name="kerchief-context"):
            ready[frame.index] = values
            yield frame

    return passed(), lambda frame: ready.pop(frame.index)


def _measured(
    segmented: Iterable[Segmentation], area_of: Callable[[Segmentation], dict[str, Any]],
    read_ahead: int,
) -> Iterator[tuple[Segmentation, Callable[[], dict[str, Any]]]]:  # fmt: skip
    """Each result with a call giving its area values, computed in a thread (NumPy and
    OpenCV release the GIL): with ``read_ahead``, by ``MEASURE_WORKERS`` threads while the
    next frames are segmented (throughput); without (live), the frame's own while the
    caller reads its wrist signals and simulator prediction (latency)."""
    if read_ahead:

        def pair(result: Segmentation) -> tuple[Segmentation, dict[str, Any]]:
            return result, area_of(result)

        measured = ordered_map(pair, segmented, MEASURE_WORKERS, name="kerchief-measure")
        for result, values in measured:
            yield result, (lambda v=values: v)
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kerchief-measure") as pool:
        for result in segmented:
            yield result, pool.submit(area_of, result).result
