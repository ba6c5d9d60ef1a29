"""Prepare a recorded session for the measuring stage, and replay it into the timeline.

``prepare_session`` reads the session (frame timestamps, calibration, the whole-session
clock fit and wrist log for the summary's statistics). :class:`RecordedContext` replays the
session into a :class:`~kerchief.stage.timeline.SessionTimeline` as live would have fed it
(every frame onto the clock in order; the CAN log in file order, only as far as each frame
needs) and hands its per-frame values to :func:`kerchief.stage.measure.measure_frames`;
:func:`iter_frame_records` streams a prepared session through it.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kerchief.capture.clock import ClockFit, fit_clock, frame_timing
from kerchief.capture.problems import Problems
from kerchief.capture.rig import session_protocol
from kerchief.capture.session_reader import IndexRow, SessionReader
from kerchief.control.bulk_decode import CanColumns, decode_columns
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.protocol import DecodeStats, WristProtocol
from kerchief.control.wrist_log import WristLog, wrist_log_from_columns
from kerchief.errors import DataError
from kerchief.segmentation import Segmenter
from kerchief.stage.measure import FRAME_WORKERS, Calibration, FrameLoad, measure_frames
from kerchief.stage.options import ProcessOptions
from kerchief.stage.sim_model import session_sim_params as _sim_params
from kerchief.stage.timeline import SessionTimeline, replay_can, session_timeline
from kerchief.types import Frame, FrameRecord, Intrinsics, SessionContext, WristGeometry

# CAN messages a recorded session's replay pushes at once (the log is decoded once, in
# prepare_session): with read-ahead (process) ~1 s of the twin's log, a push's fixed cost
# (~1.7 ms, in the context's thread) spread thin; a paced replay (live --replay) about one
# frame's worth, so no frame's latency carries a large push
REPLAY_CHUNK = 2048
PACED_REPLAY_CHUNK = 96


@dataclass
class PreparedSession:
    """Everything about a session that is read before frames stream."""

    reader: SessionReader
    context: SessionContext
    calibration: Calibration
    intrinsics: Intrinsics
    geometry: WristGeometry
    reference_area_m2: float
    frame_index: np.ndarray  # valid index rows, in order
    device_t_ns: np.ndarray
    host_t_ns: np.ndarray
    clock: ClockFit | None  # the whole-session fit: the summary's report on the camera clock
    timing: dict[str, Any]
    wrist: WristLog | None = None  # the whole log: the summary's tracking statistics, sim fit
    protocol: Any = None
    wrist_problems: list[str] = field(default_factory=list)
    sim_model: dict | None = None
    timeline: SessionTimeline | None = None  # the one a RecordedContext replayed into
    can_columns: CanColumns | None = None  # can.blf decoded, file order: what the replay feeds

    @property
    def drive_t0_ns(self) -> int | None:
        """The first commanded sample: time zero of t90 (None before a replay)."""
        return None if self.timeline is None else self.timeline.drive_t0_ns

    @property
    def sim(self) -> dict[str, Any] | None:
        """What the replay's simulator predicted, for the summary (None without one)."""
        sim = None if self.timeline is None else self.timeline.sim
        if sim is None or not sim.history_t_ns:
            return None
        model = self.sim_model or {"source": "reference scene", "params": {}}
        return {"ensemble_seeds": sim.seeds, "ensemble_final_unfolding": sim.final_unfolding(),
                "model": model}  # fmt: skip


def _decode_wrist(p: PreparedSession) -> tuple[WristLog | None, list]:
    """The whole wrist log, for the summary's tracking statistics and ``sim fit`` (the
    per-frame values come from the timeline)."""
    if not p.reader.can_path.exists():
        return None, ["no can.blf in the session: no commands, encoders or simulator comparison"]
    # the one pass over the file: the replay pushes windows of these columns
    decoded = DecodeStats()
    p.can_columns = decode_columns(p.protocol or WristProtocol(), p.reader.can_frames(), decoded)
    log = wrist_log_from_columns(p.can_columns, decoded, geometry=p.geometry)
    problems = []
    if log.stats.unknown_frames:
        problems.append(f"{log.stats.unknown_frames} CAN frames with unknown ids skipped")
    if log.stats.wrong_length_frames:
        problems.append(f"{log.stats.wrong_length_frames} CAN frames with a wrong length skipped")
    if len(log) == 0:
        problems.append(f"no joint-encoder frames decoded from can.blf ({log.stats.as_dict()})")
        return None, problems
    t = log.columns["t_ns"]
    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t) < 0):
        problems.append("CAN log timestamps go backwards; sorted by time for the statistics")
    cols = {k: v[order] for k, v in log.columns.items()}
    keep = np.concatenate([[True], np.diff(cols["t_ns"]) > 0])
    if not keep.all():
        problems.append(f"{int((~keep).sum())} encoder frames with repeated timestamps dropped")
    kept = {k: v[keep] for k, v in cols.items()}
    return WristLog(kept, log.stats, log.reference, source=log.source), problems


def prepare_session(session_dir: str | Path, options: ProcessOptions) -> PreparedSession:
    reader = SessionReader(session_dir)
    manifest = reader.manifest
    index, device, host = reader.timestamps()
    if len(index) == 0:
        raise DataError(f"{session_dir}: the session has no readable frames in frames.csv")
    clock = fit_clock(device, host) if len(index) >= 2 and np.all(device >= 0) else None
    timing = frame_timing(device, manifest.camera.fps).to_dict() if len(device) > 1 else {}
    prepared = PreparedSession(
        reader=reader,
        context=SessionContext(str(session_dir), manifest, float(manifest.camera.fps)),
        calibration=Calibration.from_manifest(manifest),
        intrinsics=manifest.camera.color_intrinsics(),
        geometry=manifest.wrist.to_geometry(),
        reference_area_m2=float(manifest.handkerchief.unfolded_area_m2),
        frame_index=index,
        device_t_ns=device,
        host_t_ns=host,
        clock=clock,
        timing=timing,
        sim_model=options.sim_params,
    )
    if reader.can_path.exists():
        prepared.protocol = session_protocol(reader.root)  # the rig's, stored in the session
    prepared.wrist, prepared.wrist_problems = _decode_wrist(prepared)
    return prepared


def commanded_path(p: PreparedSession) -> tuple[np.ndarray, np.ndarray] | None:
    """The decoded commands as the simulator's drive: host ns and the fingertip path in the
    rotation plane (n, 2) metres; None without at least two commanded samples."""
    if p.wrist is None:
        return None
    c = p.wrist.reference if p.wrist.reference is not None else p.wrist.columns
    ok = np.isfinite(c["cmd_alpha"]) & np.isfinite(c["cmd_beta"])
    if ok.sum() < 2:
        return None
    tip = fingertip_position_m(c["cmd_alpha"][ok], c["cmd_beta"][ok], p.geometry)
    return c["t_ns"][ok], tip[:, :2]


def measured_path(p: PreparedSession) -> tuple[np.ndarray, np.ndarray] | None:
    """The fingertip path the joint encoders measured, like :func:`commanded_path`: the path
    the cloth actually followed (for calibrating the cloth apart from the wrist's tracking)."""
    if p.wrist is None:
        return None
    c = p.wrist.columns
    ok = np.isfinite(c["meas_alpha"]) & np.isfinite(c["meas_beta"])
    if ok.sum() < 2:
        return None
    tip = fingertip_position_m(c["meas_alpha"][ok], c["meas_beta"][ok], p.geometry)
    return c["t_ns"][ok], tip[:, :2]


def session_sim_params(p: PreparedSession, model: dict | None = None):
    """The reference scene with this session's cloth size, or a fitted ``model`` on it
    (:func:`kerchief.stage.sim_model.sim_model`)."""
    return _sim_params(p.context.manifest, model)


class RecordedContext:
    """A recorded session replayed into its timeline: per-frame time, wrist signals and
    simulator prediction, as live computes them from the same messages."""

    def __init__(
        self, prepared: PreparedSession, options: ProcessOptions, chunk: int = REPLAY_CHUNK
    ) -> None:
        self.prepared = prepared
        timeline = session_timeline(prepared.context.manifest, prepared.protocol, options)
        prepared.timeline = self.timeline = timeline
        # every frame of the session onto the clock, in order, as live saw them arrive
        stamps = zip(prepared.frame_index, prepared.device_t_ns, prepared.host_t_ns, strict=True)
        self.times = {int(i): timeline.frame_time_ns(int(i), int(d), int(h)) for i, d, h in stamps}
        self.origin_ns: int | None = self.times[int(prepared.frame_index[0])]
        self._pull: Callable[[int], None]
        if prepared.wrist is None:
            timeline.end_can()
            self._pull = lambda t_ns: None
        else:
            self._pull = replay_can(timeline, prepared.can_columns, chunk=chunk)

    def time_ns(self, frame: Frame) -> int | None:
        return self.times.get(frame.index)

    def signals(self, frame: Frame, t_ns: int) -> tuple[dict[str, float], list[str]]:
        self._pull(t_ns)
        return self.timeline.signals_at(t_ns)

    def simulated(self, frame: Frame, t_ns: int) -> tuple[float, Any, Any] | None:
        self._pull(t_ns)
        return self.timeline.simulated_at(t_ns)


def iter_frame_records(
    prepared: PreparedSession,
    options: ProcessOptions,
    frames: Iterable[Frame] | None = None,
    on_frame: Callable[[int], None] | None = None,
    segmenter: Segmenter | None = None,
    workers: int = FRAME_WORKERS,
) -> Iterator[FrameRecord]:
    """A prepared session's frames (default: all of them, decoded by the stage's workers,
    :func:`frame_loads`) through the measuring stage, one record per frame. ``workers`` 0:
    no read-ahead (a paced replay: reading ahead from its queue would hold each frame back
    until the next ones arrive), the frames decoded in turn."""
    if frames is None:
        frames = frame_loads(prepared.reader) if workers else prepared.reader.frames()
    return measure_frames(
        frames,
        RecordedContext(prepared, options, REPLAY_CHUNK if workers else PACED_REPLAY_CHUNK),
        prepared.calibration,
        options,
        segmenter=segmenter,
        num_frames=len(prepared.frame_index),
        problems=prepared.reader.problems,
        on_frame=on_frame,
        workers=workers,
    )


class _Recorded(Problems):
    """Problems found reading a frame or the index, kept as (kind, message) to be added in
    frame order."""

    def __init__(self) -> None:
        super().__init__()
        self.added: list[tuple[str, str]] = []

    def add(self, kind: str, message: str) -> None:
        self.added.append((kind, message))


def _load(reader: SessionReader, row: IndexRow, before: list[tuple[str, str]]) -> tuple:
    view = copy.copy(reader)  # the reader's load_frame, with its problems recorded apart
    view.problems = found = _Recorded()
    return view.load_frame(row), before + found.added


def frame_loads(reader: SessionReader) -> Iterator[FrameLoad]:
    """``reader.frames()`` still to decode: one call a valid index row, decoding its frame
    (in whichever thread calls it: OpenCV's decoders release the GIL) and giving it with the
    problems found reading the index up to its row and decoding it, for the stage to add in
    frame order; a last call gives no frame, only the index's problems after its last row.
    Through :func:`~kerchief.stage.measure.measure_frames` they give every frame, problem
    and count ``reader.frames()`` gives, in the same order."""
    found = _Recorded()
    for row in reader.index_rows(found):
        before, found.added = found.added, []
        yield functools.partial(_load, reader, row, before)
    after = found.added
    yield lambda: (None, after)
