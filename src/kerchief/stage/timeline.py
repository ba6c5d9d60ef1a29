"""One session timeline: the wrist signals and the simulator drive, fed message by message.

``process`` replays a recorded session into a :class:`SessionTimeline` (frames in order,
the CAN log in file order, pulled only as far as each frame needs); ``live`` pushes CAN
frames from the bus reader and frames from the camera as they arrive, and waits (at most
``wait_ns``) for the later sample an interpolation needs. Both read every per-frame value
from the same object with the same rules, so the same frame gives the same numbers:

- frame exposure times: :class:`~kerchief.capture.clock.RunningClock` (the envelope fit on
  the frames so far) minus the calibrated latency;
- CAN: every message through the session's :class:`WristProtocol`; each joint-encoder frame
  adds a row holding the latest value of every bus signal (rows from pairs of motor
  estimates stand in until the first encoder frame, as ``decode_wrist_log`` does); rows
  and reference frames whose time does not increase are dropped and counted;
- at a frame: each signal interpolated between the row before and the first row at or after
  it (:func:`~kerchief.metrics.align.interpolate_pair`, angles the short way round), the
  command between ``Wrist_Reference`` frames once the bus has sent one; NaN across a gap over
  ``max_gap_ns``. A later sample that is not there within ``wait_ns`` of the exposure never
  came: NaN and the row flag ``wrist_late`` (identical in both paths);
- the simulator (:class:`~kerchief.stage.simulate.IncrementalSimulator`) advanced to each
  frame on the commanded fingertip path up to and including the first sample after it.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Iterable
from typing import Any

import can
import numpy as np

from kerchief.capture.clock import RunningClock
from kerchief.control import can_rows
from kerchief.control.bulk_decode import CanColumns, decode_columns
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.protocol import DecodeStats, WristProtocol
from kerchief.control.wrist_log import (
    BUS_COLUMNS,
    SOURCE_JOINT_ENCODERS,
    SOURCE_MOTOR_ENCODERS,
    fingertip_columns,
    row_angles,
)
from kerchief.errors import ConfigError
from kerchief.metrics.align import interpolate_pair
from kerchief.types import Frame, WristGeometry

MAX_SIGNAL_GAP_NS = 100_000_000  # a longer gap in the wrist log is not bridged
DEFAULT_WAIT_NS = 150_000_000  # how long after an exposure its later samples may come
DEFAULT_RETENTION_NS = 30_000_000_000  # history kept behind the newest row
STALL_S = 1.0  # live: wall time beyond the wait after which a stalled source is given up
WRIST_LATE = "wrist_late"  # row flag: a later CAN sample did not come within the wait
WRIST_GAP = "wrist_gap"  # row flag: the frame sits in a gap longer than max_gap_ns
# metrics column -> timeline signal
SIGNAL_COLUMNS = {
    "cmd_alpha_rad": "cmd_alpha",
    "cmd_beta_rad": "cmd_beta",
    "meas_alpha_rad": "meas_alpha",
    "meas_beta_rad": "meas_beta",
    "joint_1_rad": "joint_1",
    "joint_2_rad": "joint_2",
    "motor_cmd_1_rev": "motor_cmd_1",
    "motor_cmd_2_rev": "motor_cmd_2",
    "motor_pos_1_rev": "motor_pos_1",
    "motor_pos_2_rev": "motor_pos_2",
    "motor_vel_1_rev_s": "motor_vel_1",
    "motor_vel_2_rev_s": "motor_vel_2",
}
_ANGLES = ("cmd_alpha", "meas_alpha")  # phase-like: interpolated the short way round
_ROW_SIGNALS = tuple(dict.fromkeys(SIGNAL_COLUMNS.values()))


class SessionTimeline:
    """Thread-safe: ``push_can`` from the CAN reader, ``frame_time_ns`` from the source,
    ``signals_at`` / ``simulated_at`` from the measuring stage."""

    def __init__(
        self,
        geometry: WristGeometry | None = None,
        protocol: WristProtocol | None = None,
        *,
        latency_ns: int = 0,
        wait_ns: int = DEFAULT_WAIT_NS,
        max_gap_ns: int = MAX_SIGNAL_GAP_NS,
        retention_ns: int | None = DEFAULT_RETENTION_NS,
        motor_zero_rev: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if not (0 <= wait_ns <= 10_000_000_000):
            raise ConfigError(f"the wrist wait must be 0..10 s, got {wait_ns} ns")
        self.geometry = geometry or WristGeometry()
        self.protocol = protocol or WristProtocol()
        self.latency_ns, self.wait_ns, self.max_gap_ns = int(latency_ns), int(wait_ns), max_gap_ns
        self.retention_ns = retention_ns
        self.motor_zero_rev = motor_zero_rev
        self.stats = DecodeStats()
        self.bad_timestamps = 0
        self.clock = RunningClock()
        self.sim: Any = None  # an IncrementalSimulator reading this timeline, if any
        self._current = dict.fromkeys(BUS_COLUMNS, math.nan)
        self._encoder = can_rows.Series()  # rows at joint-encoder frames
        self._motor = can_rows.Series()  # rows once both motor estimates came anew
        self._reference = can_rows.Series()  # Wrist_Reference frames: (cmd_alpha, cmd_beta)
        self._fresh: set[str] = set()
        self._newest_msg_ns: int | None = None
        self._exposures: dict[int, int] = {}
        self._newest_frame_ns: int | None = None
        self._ended = False
        self._cond = threading.Condition()
        self.drive_t0_ns: int | None = None  # first commanded row: time zero of t90
        self.encoder_rows = 0
        self.flag_counts: dict[str, int] = {WRIST_LATE: 0, WRIST_GAP: 0}

    # -- feeding -------------------------------------------------------------------------

    def push_can(self, msg: can.Message) -> None:
        self.push_batch((msg,))

    def push_batch(self, messages: Iterable[can.Message]) -> None:
        """Feed frames in arrival order: one from a bus reader, the frames of a control
        step, or a whole recorded log at once; the same rows whichever way it is cut."""
        self.push_decoded(decode_columns(self.protocol, messages, self.stats))

    def push_decoded(self, cols: CanColumns) -> None:
        """Feed frames decoded already (:func:`decode_columns` with this timeline's protocol,
        in arrival order): a recorded log decoded once, replayed a window at a time."""
        with self._cond:
            self._push_columns(cols)
            self._cond.notify_all()

    def end_can(self) -> None:
        """No more CAN messages will come: waiting for one returns at once."""
        with self._cond:
            self._ended = True
            self._cond.notify_all()

    def _push_columns(self, cols: CanColumns) -> None:
        self.bad_timestamps += cols.bad_timestamps
        if len(cols) == 0:
            return
        t = cols.t_ns
        newest = int(t.max())
        self._newest_msg_ns = (
            newest if self._newest_msg_ns is None else max(self._newest_msg_ns, newest)
        )
        bus = can_rows.forward_filled(cols, self._current, BUS_COLUMNS)
        ref = self._reference
        is_ref = np.flatnonzero(cols.carries("cmd_alpha") & cols.carries("cmd_beta"))
        had_reference = ref.first_ns is not None
        keep = can_rows.increasing(t[is_ref], ref.newest_ns)
        ab = (
            np.column_stack(
                [cols.values_at("cmd_alpha", is_ref), cols.values_at("cmd_beta", is_ref)]
            )
            if is_ref.size
            else np.zeros((0, 2))
        )
        ref.extend(t[is_ref], ab, keep)
        ref.trim(self.retention_ns)
        first_ref = can_rows.first_true(keep)
        # Wrist_Reference seen by each frame (a frame's own reference comes before its row)
        seen = np.full(len(t), had_reference)
        if first_ref is not None:
            seen[int(is_ref[first_ref]) :] = True
        encoder = cols.carries("joint_1")
        enc_at = np.flatnonzero(encoder)
        enc_before = self._encoder.first_ns
        enc_keep = self._add_rows(self._encoder, bus, seen, t, enc_at, SOURCE_JOINT_ENCODERS)
        self.encoder_rows += int(enc_keep[0].sum())
        motor_at = can_rows.motor_pair_rows(cols, self._fresh, encoder)
        motor_keep = self._add_rows(self._motor, bus, seen, t, motor_at, SOURCE_MOTOR_ENCODERS)
        if self.drive_t0_ns is None:
            self.drive_t0_ns = can_rows.first_commanded(
                t, enc_at, enc_keep, motor_at, motor_keep, enc_before
            )

    def _add_rows(self, series: can_rows.Series, bus, seen, t, at, source: str):
        """Rows at frames ``at``: (kept, commanded) masks."""
        values = {c: bus[c][at] for c in BUS_COLUMNS}
        angles = row_angles(values, self.geometry, reference=seen[at], source=source,
                            motor_zero_rev=self.motor_zero_rev)  # fmt: skip
        values.update(angles)
        table = (
            np.column_stack([values[s] for s in _ROW_SIGNALS])
            if at.size
            else np.zeros((0, len(_ROW_SIGNALS)))
        )
        keep = can_rows.increasing(t[at], series.newest_ns)
        series.extend(t[at], table, keep)
        series.trim(self.retention_ns)
        commanded = np.isfinite(values["cmd_alpha"]) & np.isfinite(values["cmd_beta"])
        return keep, commanded

    def frame_time_ns(self, index: int, device_t_ns: int | None, host_t_ns: int) -> int:
        """A frame's exposure on the host clock (each frame put on the clock once, in the
        order frames arrive: call it for every frame the session holds, dropped or not)."""
        with self._cond:
            t = self._exposures.get(int(index))
            if t is None:
                t = self.clock.host_ns(device_t_ns, host_t_ns) - self.latency_ns
                self._exposures[int(index)] = t
                newest = self._newest_frame_ns
                self._newest_frame_ns = t if newest is None else max(newest, t)
                self._cond.notify_all()
            return t

    def exposure_of(self, frame: Frame) -> int:
        return self.frame_time_ns(frame.index, frame.device_t_ns, frame.t_ns)

    def forget_frame(self, index: int) -> None:
        with self._cond:
            self._exposures.pop(index, None)

    # -- waiting (live) ------------------------------------------------------------------

    def ready_for(self, t_ns: int) -> bool:
        """True once every sample a frame at ``t_ns`` needs has come (or can no longer)."""
        newest = self._newest_msg_ns
        if self._ended or (newest is not None and newest > t_ns + self.wait_ns):
            return True
        rows = self._rows_for(t_ns)
        if rows.newest_ns is None or rows.newest_ns < t_ns:
            return False
        ref = self._reference
        return ref.first_ns is None or ref.first_ns > t_ns or ref.newest_ns >= t_ns

    def wait_for(self, t_ns: int, timeout_s: float) -> bool:
        """Live: block until :meth:`ready_for`, or until a frame exposed more than
        ``wait_ns`` after ``t_ns`` has come while the samples have not (time has moved on:
        they never came), or ``timeout_s`` of wall time (a source that stalled). False
        on the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self.ready_for(t_ns):
                if (
                    self._newest_frame_ns is not None
                    and self._newest_frame_ns > t_ns + self.wait_ns
                ):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    # -- reading -------------------------------------------------------------------------

    def _source_at(self, t_ns: int) -> str:
        first = self._encoder.first_ns
        return (
            SOURCE_JOINT_ENCODERS
            if first is not None and first <= t_ns
            else (SOURCE_MOTOR_ENCODERS)
        )

    def _rows_for(self, t_ns: int) -> can_rows.Series:
        return self._encoder if self._source_at(t_ns) == SOURCE_JOINT_ENCODERS else self._motor

    def _at(self, series: can_rows.Series, t_ns: int, names: tuple[str, ...], flags: set[str]):
        """Each of ``names`` at ``t_ns`` from ``series`` (NaN, and why in ``flags``)."""
        nan = dict.fromkeys(names, math.nan)
        if series.newest_ns is None or t_ns < series.t_ns[0]:
            return nan
        where = series.bracket(t_ns)
        if where is None or series.t_ns[where[1]] > t_ns + self.wait_ns:
            flags.add(WRIST_LATE)
            return nan
        i, j = where
        t0, t1 = series.t_ns[i], series.t_ns[j]
        if t1 - t0 > self.max_gap_ns:
            flags.add(WRIST_GAP)
            return nan
        out = {}
        rows = series.values
        for k, name in enumerate(names):
            v0, v1 = float(rows[i, k]), float(rows[j, k])
            out[name] = interpolate_pair(t0, v0, t1, v1, t_ns, angle=name in _ANGLES)
        return out

    def signals_at(self, t_ns: int) -> tuple[dict[str, float], list[str]]:
        """The metrics table's wrist columns at ``t_ns`` and the row flags they raise."""
        flags: set[str] = set()
        with self._cond:
            values = self._at(self._rows_for(t_ns), t_ns, _ROW_SIGNALS, flags)
            ref = self._reference
            if ref.first_ns is not None and ref.first_ns <= t_ns:
                values.update(self._at(ref, t_ns, ("cmd_alpha", "cmd_beta"), flags))
        out = {column: values[name] for column, name in SIGNAL_COLUMNS.items()}
        out.update(fingertip_columns(out, self.geometry))
        for flag in flags:
            self.flag_counts[flag] += 1
        return out, sorted(flags)

    def newest_row_ns(self) -> int | None:
        """The time of the newest wrist row (encoder rows once there are any)."""
        with self._cond:
            rows = self._encoder if self._encoder.t_ns else self._motor
            return rows.newest_ns

    def commanded_path(self, since_ns: int, until_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns, fingertip xyz in the base frame) of the commanded samples from the one at
        or before ``since_ns`` through the first one at or after ``until_ns`` (and none
        later than ``until_ns + wait_ns``): the reference frames once the bus has sent one,
        else the rows' commands."""
        with self._cond:
            ref = self._reference
            if ref.first_ns is not None and ref.first_ns <= until_ns:
                series, cols = ref, (0, 1)
            else:
                series = self._rows_for(until_ns)
                cols = (_ROW_SIGNALS.index("cmd_alpha"), _ROW_SIGNALS.index("cmd_beta"))
            lo = max(0, bisect.bisect_right(series.t_ns, since_ns) - 1)
            hi = bisect.bisect_left(series.t_ns, until_ns)
            if hi < len(series.t_ns) and series.t_ns[hi] <= until_ns + self.wait_ns:
                hi += 1
            t = np.array(series.t_ns[lo:hi], dtype=np.int64)
            ab = series.values[lo:hi][:, list(cols)] if hi > lo else np.zeros((0, 2))
        ab = ab.reshape(len(t), 2)
        ok = np.isfinite(ab).all(axis=1)
        return t[ok], fingertip_position_m(ab[ok, 0], ab[ok, 1], self.geometry).reshape(-1, 3)

    def simulated_at(self, t_ns: int) -> tuple[float, Any, Any] | None:
        if self.sim is None or not self.sim.advance_to(t_ns):
            return None
        return self.sim.unfolding(), self.sim.positions_m, self.sim.contact_m

    def problems(self) -> list[str]:
        """What feeding skipped, in words (the session summary's problems)."""
        out = []
        for what, n in (("joint-encoder rows", self._encoder.dropped),
                        ("motor-estimate rows", self._motor.dropped),
                        ("reference frames", self._reference.dropped)):  # fmt: skip
            if n:
                out.append(f"{n} CAN {what} whose time did not increase dropped")
        if self.bad_timestamps:
            out.append(f"{self.bad_timestamps} CAN frames with a damaged timestamp skipped")
        for flag, n in self.flag_counts.items():
            if n:
                out.append(f"{n} frames flagged {flag}")
        return out


def replay_can(timeline: SessionTimeline, log: CanColumns, chunk: int = 1):
    """A puller for a recorded log decoded once (:func:`decode_columns`, file order):
    ``pull(t_ns)`` feeds its frames (``chunk`` messages of the file at a time, each window
    what decoding those messages alone gives) until the timeline is ready for a frame at
    ``t_ns`` or the log ends: only as far as the frame needs, as live would have it (a
    chunk reads ahead at most ``chunk`` messages; every cut of the log gives the same rows)."""
    sent = 0

    def pull(t_ns: int) -> None:
        nonlocal sent
        while not timeline.ready_for(t_ns):
            if sent >= log.messages:
                timeline.end_can()
                return
            timeline.push_decoded(log.window(sent, sent + chunk))
            sent += chunk

    return pull


def session_timeline(
    manifest: Any,
    protocol: WristProtocol | None,
    options: Any,
    *,
    retention_ns: int | None = DEFAULT_RETENTION_NS,
) -> SessionTimeline:
    """The timeline of a session (its manifest's geometry and latency, the rig's protocol),
    with the simulator attached when ``options`` (ProcessOptions) ask for it."""
    from kerchief.stage.measure import Calibration
    from kerchief.stage.sim_model import session_sim_params
    from kerchief.stage.simulate import IncrementalSimulator

    timeline = SessionTimeline(
        manifest.wrist.to_geometry(),
        protocol,
        latency_ns=Calibration.from_manifest(manifest).latency_ns,
        wait_ns=int(round(options.wrist_wait_ms * 1e6)),
        retention_ns=retention_ns,
    )
    if options.simulate:
        params = session_sim_params(manifest, options.sim_params)
        timeline.sim = IncrementalSimulator(timeline, params, seed=options.seed)
    return timeline
