"""Wiring for `kerchief record`, `kerchief import ...` and `kerchief info`.

Recording writes any frame source and any CAN bus into one session folder; the synthetic
twin (``--camera sim --can sim``) records itself in real time. Every path ends cleanly on
Ctrl-C: the frames and CAN traffic so far are on disk and the session opens.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from kerchief.capture.can_io import CAN_LOG_NAME, BusReader, open_bus
from kerchief.capture.can_log_read import import_can_log
from kerchief.capture.clock import fit_clock, frame_timing
from kerchief.capture.manifest import SessionManifest, StrategyModel, write_manifest
from kerchief.capture.rig import Rig, session_protocol
from kerchief.capture.session_reader import SessionReader
from kerchief.capture.session_writer import SessionWriter
from kerchief.checks import check_duration_s
from kerchief.errors import ConfigError, DataError, SessionError
from kerchief.fileio.safe_io import escaped
from kerchief.recording.staging import check_new_session_folder, staging_folder
from kerchief.sources.base import FrameSource

Progress = Callable[[int, int, int], None]


def parse_camera(spec: str) -> tuple[str, str | None]:
    """``sim`` | ``realsense`` | ``bag:PATH`` -> (kind, path)."""
    if spec in ("sim", "realsense"):
        return spec, None
    if spec.startswith("bag:") and len(spec) > 4:
        return "bag", spec[4:]
    raise ConfigError(f"--camera {spec!r}: use sim, realsense or bag:PATH")


def record(
    out_dir: str | os.PathLike,
    camera: str = "sim",
    can: str = "sim",
    strategy: str = "accel",
    duration_s: float = 10.0,
    seed: int = 0,
    progress: Progress | None = None,
    rig: Rig | None = None,
    sim_params: dict[str, str] | None = None,
    twin_size: tuple[int, int] | None = None,
) -> dict:
    """Record a session; returns counts. The twin runs paced to the wall clock.
    ``rig``: its geometry, cloth, CAN protocol, limits and camera settings are used and it
    is stored in the session. ``twin_size``: (width, height) of the twin's colour camera
    (default its 640x480; with a rig, its camera.width/height). ``sim_params``: NAME -> VALUE
    strings for the twin's cloth (``--sim-param``; kept in the manifest's twin settings). A
    record that fails (not one interrupted by Ctrl-C) leaves no session behind."""
    kind, path = parse_camera(camera)
    check_duration_s(duration_s)
    if (kind == "sim") != (can == "sim"):
        raise ConfigError(
            "--camera sim and --can sim go together (the twin simulates both); "
            "a real camera takes a real CAN interface such as socketcan:can0, or --can none"
        )
    if sim_params and kind != "sim":
        raise ConfigError("--sim-param sets the synthetic twin's cloth: it needs --camera sim")
    fresh = not Path(out_dir).exists() or (
        Path(out_dir).is_dir() and not any(Path(out_dir).iterdir())
    )
    try:
        if kind == "sim":
            return _record_twin(
                out_dir, strategy, duration_s, seed, progress, rig, sim_params, twin_size
            )
        return _record_device(out_dir, kind, path, can, strategy, duration_s, progress, rig)
    except BaseException:
        if fresh and Path(out_dir).is_dir():  # only what this record made is removed
            shutil.rmtree(out_dir, ignore_errors=True)
        raise


def _record_twin(out_dir, strategy, duration_s, seed, progress, rig, sim_params, twin_size) -> dict:
    from kerchief.sim.params import build_params
    from kerchief.twin.config import TwinConfig
    from kerchief.twin.run import record_twin_session

    params = None
    if sim_params:
        params = build_params(sim_params, rig.sim_params() if rig is not None else None)
    # control in a child process: with two cores the twin keeps real time
    cfg = TwinConfig(start_host_ns=None, realtime=True, control_process=True)
    if twin_size is not None:
        if rig is not None:  # the flag wins over the rig's camera size, recorded as an override
            rig = rig.with_overrides(
                **{"camera.width": twin_size[0], "camera.height": twin_size[1]}
            )
        cfg = replace(cfg, camera=replace(cfg.camera, width=twin_size[0], height=twin_size[1]))
    res = record_twin_session(
        out_dir, strategy, duration_s, seed, cfg, sim_params=params, rig=rig, progress=progress
    )
    if rig is not None:
        rig.attach(out_dir, keep_shape=True)
    return {
        "out": str(out_dir),
        "frames": res.frames_written,
        "can_messages": res.can_messages_written,
        "dropped_frames": res.frames_dropped,
        "interrupted": res.interrupted,
        "safety_stop": res.safety_stop,
        "controller": res.controller,
    }


def _record_device(out_dir, kind, path, can, strategy, duration_s, progress, rig) -> dict:
    from kerchief.sources.realsense import RealSenseSource

    if kind == "bag":
        source = RealSenseSource(file=path)
    else:
        source = RealSenseSource(**(rig.camera_options() if rig is not None else {}))
    # none: the camera alone, no can.blf
    bus = None if can == "none" else open_bus(can, **(rig.bus_options() if rig is not None else {}))
    try:
        out = record_source(out_dir, source, bus, strategy, duration_s, progress)
    finally:
        if bus is not None:
            bus.shutdown()
    return _with_rig(out, out_dir, rig)


def _with_rig(result: dict, out_dir: str | os.PathLike, rig: Rig | None) -> dict:
    if rig is not None:
        rig.attach(out_dir)
        result["rig"] = rig.name
    return result


def record_source(
    out_dir: str | os.PathLike,
    source: FrameSource,
    bus=None,
    strategy: str = "accel",
    duration_s: float | None = None,
    progress: Progress | None = None,
    source_name: str = "live",
) -> dict:
    """Write every frame of ``source`` (and, if given, everything on ``bus``) to a session."""
    frames = 0
    interrupted = False
    with source:
        manifest = SessionManifest(
            source=source_name, camera=source.camera(), strategy=StrategyModel(name=strategy)
        )
        with SessionWriter(out_dir, manifest, with_can=bus is not None) as writer:
            capture = BusReader(bus, writer.can_log).start() if bus is not None else None
            t_end = None if duration_s is None else time.monotonic() + duration_s
            try:
                while t_end is None or time.monotonic() < t_end:
                    frame = source.read(timeout_s=1.0)
                    if frame is None:
                        break
                    writer.add_frame(frame)
                    frames += 1
                    if progress is not None:
                        progress(frames, writer.can_messages_written, 0)
            except KeyboardInterrupt:
                interrupted = True
            finally:
                if capture is not None:
                    capture.stop()
            source_problems = getattr(source, "problems", None)
            problems = source_problems.summary() if source_problems is not None else []
            return {
                "out": str(out_dir),
                "frames": frames,
                "can_messages": writer.can_messages_written,
                "interrupted": interrupted,
                "problems": problems,
            }


def import_folder(
    src: str | os.PathLike,
    out_dir: str | os.PathLike,
    rig: Rig | None = None,
    camera: dict | None = None,
    progress: Progress | None = None,
) -> dict:
    """``camera``: ImageFolderSource keywords (``calibration`` or ``depth_scale_m``)."""
    from kerchief.sources.folder import ImageFolderSource

    source = ImageFolderSource(src, **(camera or {}))
    return _import(source, out_dir, f"image folder {src}", rig, progress)


def import_realsense(
    file: str | os.PathLike,
    out_dir: str | os.PathLike,
    max_pair_gap_ms: float | None = None,
    rig: Rig | None = None,
    progress: Progress | None = None,
) -> dict:
    """A RealSense recording as a session; colour and depth pair within ``max_pair_gap_ms``
    (default: half the slower stream's period). No pair at all: DataError, nothing written."""
    from kerchief.sources.realsense import RealSenseSource

    source = RealSenseSource(file=file, max_pair_gap_ms=max_pair_gap_ms)
    return _import(source, out_dir, f"RealSense {file}", rig, progress)


def _import(
    source: FrameSource,
    out_dir: str | os.PathLike,
    name: str,
    rig,
    progress: Progress | None = None,
) -> dict:
    """An import is built in a staging folder beside ``out_dir`` and renamed into place once
    complete: a kill, Ctrl-C or full disk leaves no session (and a rerun works)."""
    target = Path(out_dir)
    check_new_session_folder(target)
    with staging_folder(target) as staging:
        out = _with_rig(_staged_frames(source, staging, name, progress), staging, rig)
        out["out"] = str(out_dir)
    return out


def _staged_frames(
    source: FrameSource, staging: Path, name: str, progress: Progress | None = None
) -> dict:
    """The frames of ``source`` into the staging folder; an interrupted or empty import
    raises (the staging folder is then removed, nothing appears)."""
    out = record_source(staging, source, progress=progress, source_name=name)
    if out["interrupted"]:
        raise KeyboardInterrupt
    if out["frames"] == 0:
        problems = "; ".join(out["problems"]) or "no frame could be read"
        raise DataError(f"{escaped(name)}: no frame imported ({problems}); nothing written")
    return out


def import_rosbag(
    bag: str | os.PathLike,
    out_dir: str | os.PathLike,
    color_topic: str | None = None,
    depth_topic: str | None = None,
    max_pair_gap_ms: float | None = None,
    rig=None,
) -> dict:
    """A ROS bag (rosbag2 folder or ROS 1 .bag) as a session: colour/depth pairs, their
    calibration, and every CAN topic into ``can.blf`` (:mod:`kerchief.sources.rosbag`)."""
    from kerchief.capture.can_io import CAN_LOG_NAME, CanLogWriter
    from kerchief.capture.manifest import ClockModel
    from kerchief.capture.problems import Problems
    from kerchief.fileio.atomic import atomic_path
    from kerchief.sources.rosbag import RosbagSource, iter_can

    source = RosbagSource(bag, color_topic, depth_topic, max_pair_gap_ms)
    target = Path(out_dir)
    check_new_session_folder(target)
    with staging_folder(target) as staging:  # complete or not at all, as the other imports
        out = _staged_frames(source, staging, f"ROS bag {bag}")
        can_problems, count = Problems(), 0
        messages = iter_can(bag, can_problems)
        first = next(messages, None)
        if first is not None:  # a bag without CAN topics gives a session without can.blf
            with atomic_path(staging / CAN_LOG_NAME) as tmp, CanLogWriter(tmp) as log:
                log.write(first)
                for msg in messages:
                    log.write(msg)
                count = log.count
        reader = SessionReader(staging)
        extra = dict(reader.manifest.extra)
        extra["rosbag"] = {
            "file": str(Path(bag).resolve()),
            **source.chosen_topics,
            "distortion": source.distortion,
        }
        clock = ClockModel(
            host_clock="bag receive time of the depth image",
            camera_clock="header.stamp of the depth image",
            can_clock="bag receive time of each CAN frame",
        )
        write_manifest(
            reader.root, reader.manifest.model_copy(update={"extra": extra, "clock": clock})
        )
        out = _with_rig(out, staging, rig)
        out["can_messages"] = count
        out["can_unknown"] = _count_can(SessionReader(staging))[1] if count else None
        out["problems"] = out["problems"] + can_problems.summary()
        out["out"] = str(out_dir)
    return out


def import_can(
    session_dir: str | os.PathLike,
    log_file: str | os.PathLike,
    *,
    replace: bool = False,
    append: bool = False,
) -> dict:
    """Attach a CAN log of any python-can format to a session as ``can.blf``; a session that
    has a log already keeps it unless ``replace`` or ``append`` (merge by time), see
    :func:`~kerchief.capture.can_log_read.import_can_log`."""
    reader = SessionReader(session_dir)  # validates that this is a session
    outside = reader.guard.problem(CAN_LOG_NAME)
    if outside:
        raise SessionError(f"{escaped(str(session_dir))}: {escaped(outside)}; refused")
    had = reader.can_path.exists() and reader.can_path.stat().st_size > 0
    result = import_can_log(log_file, reader.can_path, replace=replace, append=append)
    extra = dict(reader.manifest.extra)
    extra["can_import"] = {"file": str(Path(log_file).resolve()), "messages": result.count}
    write_manifest(reader.root, reader.manifest.model_copy(update={"extra": extra}))
    return {
        "session": str(session_dir),
        "can_messages": result.count,
        "can_messages_in_session": result.written,
        "duplicates": result.duplicates,
        "replaced_existing_log": had and replace,
        "appended": had and append,
        "first_t_s": result.first_t_s,
        "last_t_s": result.last_t_s,
        "problems": result.problems.summary(),
    }


def session_info(session_dir: str | os.PathLike) -> dict:
    """Counts, clock fit and problems of a session, without decoding any image."""
    reader = SessionReader(session_dir)
    fps_nominal = reader.manifest.camera.fps
    idx, dev, host = [], [], []
    for row in reader.index_rows():
        bad = reader.check_files(row)
        if bad is not None:
            reader.problems.add("corrupt_frame", f"frame {row.index}: {bad}; skipped")
            continue
        idx.append(row.index)
        dev.append(row.device_t_ns)
        host.append(row.host_t_ns)
    dev_a, host_a = np.array(dev, np.int64), np.array(host, np.int64)
    n = len(idx)
    clock = {"offset_ms": None, "drift_ppm": None, "residual_ms": None}
    if n >= 2:
        try:
            fit = fit_clock(dev_a, host_a)
            clock = {
                "offset_ms": fit.offset_ms,
                "drift_ppm": fit.drift_ppm,
                "residual_ms": fit.residual_ms,
                "outliers": fit.n_outliers,
            }
        except DataError as err:
            reader.problems.add("clock_fit", str(err))
    timing = frame_timing(dev_a, fps_nominal)
    span_s = float(dev_a[-1] - dev_a[0]) / 1e9 if n >= 2 else 0.0
    can_count, unknown = _count_can(reader)
    return {
        "session": str(session_dir),
        "frames": n,
        "duration_s": span_s + (1.0 / fps_nominal if n else 0.0),
        "fps": (n - 1) / span_s if span_s > 0 else None,
        "fps_nominal": fps_nominal,
        "can_messages": can_count,
        "can_unknown": unknown,
        "clock": clock,
        "dropped_frames": timing.dropped_frames,
        "duplicated_frames": timing.duplicated_frames,
        "problems": reader.problems.summary(),
    }


def _count_can(reader: SessionReader) -> tuple[int, int | None]:
    if not reader.can_path.exists():
        return 0, None
    try:
        from kerchief.control.protocol import WristProtocol

        known = (session_protocol(reader.root) or WristProtocol()).known_frame_ids
    except (ImportError, SessionError, ConfigError) as exc:  # protocol unusable: count only
        reader.problems.add("rig", f"the session's CAN protocol cannot be built ({exc})")
        known = None
    count = unknown = 0
    for msg in reader.can_messages():
        count += 1
        if known is not None and msg.arbitration_id not in known:
            unknown += 1
    return count, unknown if known is not None else None
