"""The Rerun sink: one recording per session, laid out as in :mod:`rerun_layout`.

Two ways of sending, same entities and values:

- streaming (live, replay, or a viewer is attached): every record is logged as it comes;
- columns (file only, ``kerchief process --rrd``): images are still logged per frame (so
  memory stays flat) but every scalar series, pose and simulated cloth is kept as arrays and
  sent whole with ``send_columns`` when the sink closes.

A recording file is written under a temporary name (``.session.rrd.<random>.tmp.rrd``, which
``batch.remove_stale_temp_files`` cleans up after a crash) and renamed when complete: a
``.rrd`` cut mid-write cannot be read back.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from kerchief.errors import ConfigError, DataError
from kerchief.fileio.atomic import temp_path_next_to
from kerchief.metrics.series import mean_and_cv
from kerchief.sinks import rerun_layout as L
from kerchief.types import FrameRecord, SessionContext

DEFAULT_CV_WINDOW_S = 1.0
DEFAULT_JPEG_QUALITY = 85


class RunningCV:
    """CV (std / mean) of the finite values within a trailing time window."""

    def __init__(self, window_s: float = DEFAULT_CV_WINDOW_S) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise DataError(f"CV window must be a positive number of seconds, got {window_s}")
        self.window_ns = round(window_s * 1e9)
        self._items: deque[tuple[int, float]] = deque()

    def push(self, t_ns: int, value: float) -> float:
        if math.isfinite(value):
            self._items.append((int(t_ns), float(value)))
        while self._items and self._items[0][0] <= t_ns - self.window_ns:
            self._items.popleft()
        if len(self._items) < 2:
            return float("nan")
        return mean_and_cv(np.fromiter((v for _, v in self._items), dtype=float))[1]


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _check_port_free(bind: str, port: int) -> None:
    """Refuse a taken port now: Rerun's server thread fails later, at the first flush."""
    import socket

    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        try:
            probe.bind((bind, port))
        except OSError as err:
            raise ConfigError(
                f"cannot serve on {bind}:{port} ({err.strerror}); choose another --grpc-port "
                "or leave it out (a free port is picked)"
            ) from None


class RerunSink:
    """A :class:`~kerchief.types.Sink` writing a Rerun recording.

    ``save_path``: write a ``.rrd`` file (atomically). ``serve``: a ``(bind_ip, port)`` to
    host a gRPC server in this process (see :mod:`rerun_viewer` for the web viewer).
    ``connect_url``: stream to a running viewer. ``columns`` defaults to True when the only
    target is a file. ``images=False`` leaves the camera images out (metrics only).
    """

    def __init__(
        self,
        save_path: str | os.PathLike | None = None,
        *,
        serve: tuple[str, int] | None = None,
        connect_url: str | None = None,
        columns: bool | None = None,
        images: bool = True,
        jpeg_quality: int = DEFAULT_JPEG_QUALITY,
        cv_window_s: float = DEFAULT_CV_WINDOW_S,
        recording_id: str | None = None,
        server_memory_limit: str = "1GiB",
    ) -> None:
        if save_path is None and serve is None and connect_url is None:
            raise DataError("RerunSink needs a target: save_path, serve or connect_url")
        self.save_path = Path(save_path) if save_path is not None else None
        self.serve = serve
        self.connect_url = connect_url
        self.columns = (serve is None and connect_url is None) if columns is None else columns
        self.images = images
        self.jpeg_quality = int(jpeg_quality)
        self.recording_id = recording_id
        self.server_memory_limit = server_memory_limit
        self._cv = RunningCV(cv_window_s)
        self._rec: Any = None
        self._tmp: Path | None = None
        self._buf: dict[str, list] = {}
        self._first_index: int | None = None
        self.frames_written = 0
        self.server_uri: str | None = None

    # -- Sink protocol -------------------------------------------------------------------
    def open(self, context: SessionContext) -> None:
        import rerun as rr

        from kerchief.sim import SimParams

        manifest = context.manifest
        self._geometry = manifest.wrist.to_geometry()
        self._depth_meter = 1.0 / float(manifest.camera.depth_scale_m)
        self._edges = SimParams().edges
        rec_id = self.recording_id or f"{Path(context.session_dir).name}-{time.time_ns()}"
        self._rec = rr.RecordingStream(
            L.APPLICATION_ID, recording_id=rec_id, make_default=False, make_thread_default=False
        )
        sinks: list[Any] = []
        if self.save_path is not None:
            self._tmp = temp_path_next_to(self.save_path)
            sinks.append(rr.FileSink(self._tmp))
        if self.serve is not None:
            _check_port_free(self.serve[0], int(self.serve[1]))
            try:
                server = rr.GrpcServerSink(
                    bind_ip=self.serve[0],
                    port=int(self.serve[1]),
                    server_memory_limit=self.server_memory_limit,
                )
            except RuntimeError as err:  # the port is taken (or the address not ours)
                why = " ".join(str(err).split())[:200]
                raise ConfigError(
                    f"cannot serve on {self.serve[0]}:{self.serve[1]} ({why}); choose another "
                    "--grpc-port or leave it out (a free port is picked)"
                ) from None
            self.server_uri = server.uri
            sinks.append(server)
        if self.connect_url is not None:
            sinks.append(rr.GrpcSink(self.connect_url))
        self._rec.set_sinks(*sinks)
        self._rec.send_blueprint(L.default_blueprint())
        L.log_static_setup(self._rec, manifest)

    def write(self, record: FrameRecord) -> None:
        import rerun as rr

        rec, v = self._rec, record.values
        index = int(v.get("frame_index", record.frame.index))
        t_ns = int(v.get("t_ns", record.frame.t_ns))
        if self._first_index is None:
            self._first_index = index
        rec.set_time(L.TIMELINE_FRAME, sequence=index)
        rec.set_time(L.TIMELINE_CAPTURE, timestamp=np.datetime64(t_ns, "ns"))
        if self.images:
            self._log_images(record)
        # the live runner knows which frames the camera dropped apart from its own drops;
        # a session's frames (process --rrd) have only the camera's gaps in their index
        camera_drops = record.extras.get(
            "camera_dropped_frames", index - self._first_index - self.frames_written
        )
        scalars = {
            L.UNFOLDING_MEASURED: float(v.get("unfolding", math.nan)),
            L.UNFOLDING_SIMULATED: float(v.get("sim_unfolding", math.nan)),
            L.TRACKING_ERROR: float(v.get("tracking_error_mm", math.nan)),
            L.STEADY_CV: self._cv.push(t_ns, float(v.get("unfolding", math.nan))),
            L.DROPPED_CAMERA: float(camera_drops),
        }
        if "dropped_frames" in record.extras:
            scalars[L.DROPPED_LIVE] = float(record.extras["dropped_frames"])
        pose = self._wrist_pose(v)
        tips = {
            L.TIP_MEASURED: (v.get("meas_tip_x_m"), v.get("meas_tip_y_m"), v.get("meas_tip_z_m")),
            L.TIP_COMMANDED: (v.get("cmd_tip_x_m"), v.get("cmd_tip_y_m"), v.get("cmd_tip_z_m")),
        }
        tips = {
            k: np.array(p, float) for k, p in tips.items() if _finite(*(x or math.nan for x in p))
        }
        sim = record.sim_positions_m
        if self.columns:
            self._buffer(index, t_ns, scalars, pose, tips, record)
        else:
            for path, value in scalars.items():
                rec.log(path, rr.Scalars(value))
            if pose is not None:
                rec.log(L.WRIST_END, rr.Transform3D(translation=pose[0], mat3x3=pose[1]))
            for path, p in tips.items():
                rec.log(path, rr.Points3D([p]))
            if sim is not None:
                self._log_cloth(np.asarray(sim, float), record.contact_m)
        self.frames_written += 1
        if "received_ns" in record.extras:  # last, so it covers everything logged above
            latency_ms = (time.monotonic_ns() - int(record.extras["received_ns"])) / 1e6
            record.extras["latency_ms"] = latency_ms
            rec.log(L.LATENCY, rr.Scalars(latency_ms))

    def flush(self) -> None:
        """Block until everything logged so far has reached the targets."""
        if self._rec is not None:
            self._rec.flush()

    def close(self) -> None:
        if self._rec is None:
            return
        rec, self._rec = self._rec, None
        try:
            if self.columns and self._buf:
                self._send_columns(rec)
            rec.flush()
            rec.disconnect()  # writes the footer: from here the file is complete
        except BaseException:
            # a second Ctrl-C while finishing stops at once: the cut temp file goes, and the
            # last complete recording at ``save_path`` (if any) stays as it was
            if self._tmp is not None:
                self._tmp.unlink(missing_ok=True)
                self._tmp = None
            raise
        if self._tmp is not None:
            os.replace(self._tmp, self.save_path)
            self._tmp = None

    def abort(self) -> None:
        """Stop without producing a file (after an error the caller does not want recorded)."""
        if self._rec is not None:
            self._rec.disconnect()
            self._rec = None
        if self._tmp is not None and self._tmp.exists():
            self._tmp.unlink()
        self._tmp = None

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.abort() if exc_type is not None else self.close()

    # -- pieces --------------------------------------------------------------------------
    def _log_images(self, record: FrameRecord) -> None:
        import rerun as rr

        rec, extras, frame = self._rec, record.extras, record.frame
        if "color_file" in extras:  # straight from the session folder: no re-encoding
            rec.log(L.RGB, rr.EncodedImage(path=extras["color_file"]))
        elif frame.color is not None and frame.color.size:
            ok, buf = cv2.imencode(
                ".jpg",
                cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality],
            )
            if ok:
                rec.log(L.RGB, rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))
        if "depth_file" in extras:  # the session's 16-bit PNG as it is
            png = Path(extras["depth_file"]).read_bytes()
            rec.log(
                L.DEPTH, rr.EncodedDepthImage(png, media_type="image/png", meter=self._depth_meter)
            )
        elif frame.depth is not None and frame.depth.size:
            # raw: the recording's LZ4 chunks shrink it ~20x, PNG encoding would cost ~25 ms
            meter = self._depth_meter if frame.depth.dtype == np.uint16 else 1.0
            rec.log(L.DEPTH, rr.DepthImage(frame.depth, meter=meter))
        if record.mask is not None:
            rec.log(L.MASK, rr.SegmentationImage(np.asarray(record.mask, dtype=np.uint8)))

    def _wrist_pose(self, v: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
        from kerchief.control.kinematics import forward_kinematics

        a, b = v.get("meas_alpha_rad", math.nan), v.get("meas_beta_rad", math.nan)
        if not _finite(a, b):
            return None
        h = forward_kinematics(float(a), float(b), self._geometry.d_m)
        return h[:3, 3].copy(), h[:3, :3].copy()

    def _strips(self, sim: np.ndarray, contact: np.ndarray | None) -> tuple[list, list]:
        springs = [sim[[i, j]] for i, j in self._edges]
        tethers = [] if contact is None else [np.stack([contact, p]) for p in sim]
        return springs, tethers

    def _log_cloth(self, sim: np.ndarray, contact: Any) -> None:
        import rerun as rr

        contact = None if contact is None else np.asarray(contact, float).reshape(3)
        springs, tethers = self._strips(sim, contact)
        self._rec.log(L.CLOTH_SIM, rr.Points3D(sim))
        self._rec.log(L.CLOTH_SPRINGS, rr.LineStrips3D(springs))
        if contact is not None:
            self._rec.log(L.CLOTH_CONTACT, rr.Points3D([contact]))
            self._rec.log(L.CLOTH_TETHERS, rr.LineStrips3D(tethers))

    def _buffer(self, index, t_ns, scalars, pose, tips, record) -> None:
        b = self._buf

        def add(path: str, value: Any) -> None:
            b.setdefault(path, []).append((index, t_ns, value))

        for path, value in scalars.items():
            add(path, value)
        if pose is not None:
            add(L.WRIST_END, pose)
        for path, p in tips.items():
            add(path, p)
        if record.sim_positions_m is not None:
            contact = record.contact_m
            add(L.CLOTH_SIM, (np.asarray(record.sim_positions_m, float), contact))

    def _send_columns(self, rec: Any) -> None:
        import rerun as rr

        for path, rows in self._buf.items():
            index = np.array([r[0] for r in rows], dtype=np.int64)
            t_ns = np.array([r[1] for r in rows], dtype=np.int64)
            times = [
                rr.TimeColumn(L.TIMELINE_FRAME, sequence=index),
                rr.TimeColumn(L.TIMELINE_CAPTURE, timestamp=t_ns.astype("datetime64[ns]")),
            ]
            values = [r[2] for r in rows]
            if path == L.WRIST_END:
                cols = rr.Transform3D.columns(
                    translation=np.stack([p[0] for p in values]),
                    mat3x3=np.stack([p[1] for p in values]),
                )
                rec.send_columns(path, indexes=times, columns=cols)
            elif path in (L.TIP_MEASURED, L.TIP_COMMANDED):
                cols = rr.Points3D.columns(positions=np.stack(values))
                rec.send_columns(path, indexes=times, columns=cols)
            elif path == L.CLOTH_SIM:
                self._send_cloth_columns(rec, times, values)
            else:
                rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))
        self._buf = {}

    def _send_cloth_columns(self, rec: Any, times: list, values: list) -> None:
        import rerun as rr

        sims = [s for s, _ in values]
        n = len(sims)
        rec.send_columns(
            L.CLOTH_SIM,
            indexes=times,
            columns=rr.Points3D.columns(positions=np.concatenate(sims)).partition(
                [len(sims[0])] * n
            ),
        )
        springs = [s for sim in sims for s in self._strips(sim, None)[0]]
        rec.send_columns(
            L.CLOTH_SPRINGS,
            indexes=times,
            columns=rr.LineStrips3D.columns(strips=springs).partition([len(self._edges)] * n),
        )
        if all(c is not None for _, c in values):
            contacts = [np.asarray(c, float).reshape(3) for _, c in values]
            rec.send_columns(
                L.CLOTH_CONTACT,
                indexes=times,
                columns=rr.Points3D.columns(positions=np.stack(contacts)),
            )
            tethers = [
                t for sim, c in zip(sims, contacts, strict=True) for t in self._strips(sim, c)[1]
            ]
            rec.send_columns(
                L.CLOTH_TETHERS,
                indexes=times,
                columns=rr.LineStrips3D.columns(strips=tethers).partition([len(sims[0])] * n),
            )
