"""The pipeline's stages for one session, shared by batch, replay and live.

``prepare_session`` does the per-session work that needs whole signals but no frames:
the camera clock fit, decoding the CAN log into the wrist log, the simulator's prediction
on the decoded commands. ``iter_frame_records`` then streams frames through segmentation
and measurement, one :class:`~kerchief.pipelines.records.FrameRecord` at a time, so
memory stays flat however long the session is.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kerchief.capture.session_reader import SessionReader
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.wrist_log import WristLog, decode_wrist_log, reference_at, unwrap_finite
from kerchief.errors import ConfigError, DataError
from kerchief.metrics.area import pinhole_area, unfolding_ratio
from kerchief.pipelines.records import METRICS_COLUMNS, FrameRecord, SessionContext
from kerchief.pipelines.simulate import SIM_ENSEMBLE, simulate_recorded
from kerchief.pipelines.sync import ClockFit, align_continuous, fit_clock, frame_timing
from kerchief.segmentation import ClassicalConfig, ClassicalSegmenter, Segmenter, parse_box
from kerchief.types import Frame, Intrinsics, WristGeometry

# A gap in the wrist log longer than this is not bridged by interpolation.
MAX_SIGNAL_GAP_NS = 100_000_000
# wrist-log column -> metrics column
_ALIGNED = {
    "cmd_alpha": "cmd_alpha_rad",
    "cmd_beta": "cmd_beta_rad",
    "meas_alpha": "meas_alpha_rad",
    "meas_beta": "meas_beta_rad",
    "joint_1": "joint_1_rad",
    "joint_2": "joint_2_rad",
    "motor_cmd_1": "motor_cmd_1_rev",
    "motor_cmd_2": "motor_cmd_2_rev",
    "motor_pos_1": "motor_pos_1_rev",
    "motor_pos_2": "motor_pos_2_rev",
    "motor_vel_1": "motor_vel_1_rev_s",
    "motor_vel_2": "motor_vel_2_rev_s",
}
SEGMENTERS = ("classical", "sam2")


@dataclass(frozen=True)
class ProcessOptions:
    """How a session is processed; part of the resumability hash (see batch.py)."""

    segmenter: str = "classical"
    sam2_checkpoint: str | None = None
    sam2_config: str | None = None
    sam2_image_size: int | None = None
    prompt_box: str | None = None
    # which area feeds the unfolding ratio. per_pixel by default: the paper's median form is
    # biased on a cloth that is not flat and square to the camera (docs/pipeline.md)
    area_form: str = "per_pixel"
    simulate: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.segmenter not in SEGMENTERS:
            raise ConfigError(
                f"unknown segmenter {self.segmenter!r}; choose one of {', '.join(SEGMENTERS)}"
            )
        if self.area_form not in ("median", "per_pixel"):
            raise ConfigError(f"area form must be 'median' or 'per_pixel', got {self.area_form!r}")
        if self.prompt_box is not None:
            parse_box(self.prompt_box)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def make_segmenter(
    options: ProcessOptions,
    num_frames: int | None = None,
    depth_scale_m: float = 0.001,
    device: str = "auto",
) -> Segmenter:
    """The segmenter ``options`` name; ``device`` (SAM-2 only) does not change its output."""
    if options.segmenter == "classical":
        return ClassicalSegmenter(ClassicalConfig(depth_scale=depth_scale_m), seed=options.seed)
    from kerchief.segmentation.sam2_segmenter import Sam2Config, Sam2Segmenter

    kwargs: dict[str, Any] = {
        "checkpoint": options.sam2_checkpoint,
        "num_frames": num_frames,
        "classical": ClassicalConfig(depth_scale=depth_scale_m),  # its first-frame prompt
        "device": device,
    }
    if options.sam2_config:
        kwargs["config_name"] = options.sam2_config
    if options.sam2_image_size:
        kwargs["image_size"] = options.sam2_image_size
    return Sam2Segmenter(Sam2Config(**kwargs))


@dataclass
class PreparedSession:
    """Everything about a session that is computed before frames stream."""

    reader: SessionReader
    context: SessionContext
    intrinsics: Intrinsics
    geometry: WristGeometry
    reference_area_m2: float
    frame_index: np.ndarray  # valid index rows, in order
    frame_t_ns: np.ndarray  # host-clock frame times from the clock fit (or arrival times)
    device_t_ns: np.ndarray
    clock: ClockFit | None
    timing: dict[str, Any]
    wrist: WristLog | None
    wrist_problems: list[str] = field(default_factory=list)
    aligned: dict[str, np.ndarray] = field(default_factory=dict)  # metrics column -> per frame
    drive_t0_ns: int | None = None  # first commanded sample: time zero of t90
    sim: dict[str, Any] | None = None

    def frame_position(self) -> dict[int, int]:
        return {int(i): k for k, i in enumerate(self.frame_index)}


def _decode_wrist(reader: SessionReader, geometry: WristGeometry) -> tuple[WristLog | None, list]:
    if not reader.can_path.exists():
        return None, ["no can.blf in the session: no commands, encoders or simulator comparison"]
    log = decode_wrist_log(reader.can_messages(), geometry=geometry)
    problems = []
    stats = log.stats.as_dict()
    if log.stats.unknown_frames:
        problems.append(f"{log.stats.unknown_frames} CAN frames with unknown ids skipped")
    if log.stats.wrong_length_frames:
        problems.append(f"{log.stats.wrong_length_frames} CAN frames with a wrong length skipped")
    if len(log) == 0:
        problems.append(f"no joint-encoder frames decoded from can.blf ({stats})")
        return None, problems
    t = log.columns["t_ns"]
    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t) < 0):
        problems.append("CAN log timestamps go backwards; sorted by time")
    cols = {k: v[order] for k, v in log.columns.items()}
    keep = np.concatenate([[True], np.diff(cols["t_ns"]) > 0])
    if not keep.all():
        problems.append(f"{int((~keep).sum())} encoder frames with repeated timestamps dropped")
    return WristLog({k: v[keep] for k, v in cols.items()}, log.stats, log.reference), problems


def prepare_session(session_dir: str | Path, options: ProcessOptions) -> PreparedSession:
    reader = SessionReader(session_dir)
    manifest = reader.manifest
    intrinsics = manifest.camera.color_intrinsics()
    geometry = manifest.wrist.to_geometry()
    index, device, host = reader.timestamps()
    if len(index) == 0:
        raise DataError(f"{session_dir}: the session has no readable frames in frames.csv")
    clock = None
    frame_t = host
    if len(index) >= 2 and np.all(device >= 0):
        clock = fit_clock(device, host)
        frame_t = clock.to_host_ns(device)
        if np.any(np.diff(frame_t) <= 0):  # device clock unusable: fall back to arrival times
            clock, frame_t = None, host
    # fitted times are the earliest arrival; exposure happened a known latency earlier
    frame_t = np.asarray(frame_t, dtype=np.int64) - int(round(manifest.camera.latency_ms * 1e6))
    timing = frame_timing(device, manifest.camera.fps).to_dict() if len(device) > 1 else {}
    context = SessionContext(str(session_dir), manifest, float(manifest.camera.fps))
    prepared = PreparedSession(
        reader=reader,
        context=context,
        intrinsics=intrinsics,
        geometry=geometry,
        reference_area_m2=float(manifest.handkerchief.unfolded_area_m2),
        frame_index=index,
        frame_t_ns=np.asarray(frame_t, dtype=np.int64),
        device_t_ns=device,
        clock=clock,
        timing=timing,
        wrist=None,
    )
    prepared.wrist, prepared.wrist_problems = _decode_wrist(reader, geometry)
    if prepared.wrist is not None:
        _align_wrist(prepared)
        if options.simulate:
            _simulate(prepared, options.seed)
    return prepared


_WRAPPING = ("cmd_alpha", "meas_alpha")  # phase-like angles: unwrap before interpolating


def _align_wrist(p: PreparedSession) -> None:
    c = p.wrist.columns
    t = c["t_ns"]
    has_reference = p.wrist.reference is not None
    for src, dst in _ALIGNED.items():
        if has_reference and src in ("cmd_alpha", "cmd_beta"):
            continue  # taken from the reference frames below, not held between them
        values = unwrap_finite(c[src]) if src in _WRAPPING else c[src]
        p.aligned[dst] = align_continuous(t, values, p.frame_t_ns, MAX_SIGNAL_GAP_NS)
    if has_reference:
        cmd_alpha, cmd_beta = reference_at(p.wrist, p.frame_t_ns)
        p.aligned["cmd_alpha_rad"], p.aligned["cmd_beta_rad"] = cmd_alpha, cmd_beta
    for name in ("cmd_alpha_rad", "meas_alpha_rad"):
        p.aligned[name] = np.angle(np.exp(1j * p.aligned[name]))  # back to (-pi, pi]
    cmd = fingertip_position_m(p.aligned["cmd_alpha_rad"], p.aligned["cmd_beta_rad"], p.geometry)
    meas = fingertip_position_m(p.aligned["meas_alpha_rad"], p.aligned["meas_beta_rad"], p.geometry)
    for k, axis in enumerate("xyz"):
        p.aligned[f"cmd_tip_{axis}_m"] = cmd[:, k]
        p.aligned[f"meas_tip_{axis}_m"] = meas[:, k]
    p.aligned["tracking_error_mm"] = 1e3 * np.linalg.norm(cmd - meas, axis=1)
    commanded = np.isfinite(c["cmd_alpha"]) & np.isfinite(c["cmd_beta"])
    if commanded.any():
        p.drive_t0_ns = int(t[np.flatnonzero(commanded)[0]])


def _simulate(p: PreparedSession, seed: int) -> None:
    """The simulator on the decoded commands (the fingertip path in the rotation plane),
    as an ensemble: see :func:`kerchief.pipelines.simulate.simulate_recorded`."""
    from kerchief.sim import SimParams

    c = p.wrist.reference if p.wrist.reference is not None else p.wrist.columns
    ok = np.isfinite(c["cmd_alpha"]) & np.isfinite(c["cmd_beta"])
    if ok.sum() < 2:
        return
    t = c["t_ns"][ok]
    tip = fingertip_position_m(c["cmd_alpha"][ok], c["cmd_beta"][ok], p.geometry)
    params = SimParams(tip_radius_m=float(p.context.manifest.handkerchief.tip_radius_m))
    out = simulate_recorded(
        t, tip[:, :2], p.frame_t_ns, params=params, seed=seed, ensemble=SIM_ENSEMBLE
    )
    result = out["result"]
    ft = (p.frame_t_ns - int(t[0])) * 1e-9
    inside = np.isfinite(out["frame_unfolding"])
    nearest = np.clip(np.searchsorted(result.t_s, ft), 0, len(result.t_s) - 1)
    p.sim = {
        "t0_ns": int(t[0]),
        "frame_unfolding": out["frame_unfolding"],
        "positions_m": result.positions_m,
        "contact_m": result.contact_m,
        "nearest": np.where(inside, nearest, -1),
        "ensemble_seeds": out["seeds"],
        "ensemble_final_unfolding": out["final_unfolding"],
        "drawn_seed": out["drawn_seed"],
    }


def _values_for(
    p: PreparedSession, frame: Frame, k: int, mask: np.ndarray, options: ProcessOptions
) -> dict[str, Any]:
    area = pinhole_area(
        mask, frame.depth, p.intrinsics.fx, p.intrinsics.fy, p.intrinsics.depth_scale
    )
    chosen = area.area_m2_median if options.area_form == "median" else area.area_m2_per_pixel
    t0 = int(p.frame_t_ns[0])
    values: dict[str, Any] = dict.fromkeys(METRICS_COLUMNS, math.nan)
    values.update(
        frame_index=int(frame.index),
        t_ns=int(p.frame_t_ns[k]),
        t_s=(int(p.frame_t_ns[k]) - t0) * 1e-9,
        device_t_ns=int(frame.device_t_ns if frame.device_t_ns is not None else -1),
        mask_px=int(area.mask_px),
        median_depth_m=float(area.median_depth_m),
        area_m2=float(area.area_m2_median),
        area_m2_per_pixel=float(area.area_m2_per_pixel),
        unfolding=float(unfolding_ratio(chosen, p.reference_area_m2)),
        valid_depth_fraction=float(area.valid_depth_fraction),
        flags=";".join(area.flags),
    )
    for name, series in p.aligned.items():
        values[name] = float(series[k])
    if p.sim is not None:
        values["sim_unfolding"] = float(p.sim["frame_unfolding"][k])
    return values


def prefetch(items: Iterable[Frame], depth: int = 8) -> Iterator[Frame]:
    """Decode ahead in a thread (OpenCV releases the GIL), at most ``depth`` frames ahead.

    The bounded queue keeps memory flat; an error in the reader is re-raised here.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def work() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put(exc)

    thread = threading.Thread(target=work, name="kerchief-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()


def iter_frame_records(
    prepared: PreparedSession,
    options: ProcessOptions,
    frames: Iterable[Frame] | None = None,
    on_frame: Callable[[int], None] | None = None,
    segmenter: Segmenter | None = None,
) -> Iterator[FrameRecord]:
    """Segment and measure the session's frames, yielding one record per frame.

    ``segmenter``: a pre-built one (a Ray actor keeps one loaded model across sessions);
    default: a fresh one from ``options``.
    """
    position = prepared.frame_position()
    source = prefetch(prepared.reader.frames()) if frames is None else frames
    held: deque[Frame] = deque()

    def tap() -> Iterator[Frame]:
        for frame in source:
            if frame.index not in position:
                continue
            held.append(frame)
            yield frame

    prompt = parse_box(options.prompt_box) if options.prompt_box else None
    if segmenter is None:
        segmenter = make_segmenter(
            options, len(prepared.frame_index), depth_scale_m=prepared.intrinsics.depth_scale
        )
    for n, mask in enumerate(segmenter.segment(tap(), prompt), start=1):
        frame = held.popleft()
        k = position[frame.index]
        record = FrameRecord(frame, _values_for(prepared, frame, k, mask, options), mask=mask)
        if prepared.sim is not None and prepared.sim["nearest"][k] >= 0:
            j = int(prepared.sim["nearest"][k])
            record.sim_positions_m = prepared.sim["positions_m"][j]
            record.contact_m = prepared.sim["contact_m"][j]
        if on_frame is not None:
            on_frame(n)
        yield record
