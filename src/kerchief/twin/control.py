"""The twin's control side: controller + simulated wrist on a virtual CAN bus, per frame.

:func:`control_packets` runs the 500 Hz loop up to just past each camera frame's time and
yields the joint angles at every tick plus the CAN traffic as the capture saw it
(latency, jitter, drops applied). :func:`control_packets_in_process` runs the very same
generator in a child process, so on a multi-core machine control and rendering overlap;
the packets (and so the session) are identical either way.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
import numpy as np

from kerchief.control.closed_loop import virtual_buses
from kerchief.control.controller import HierarchicalController
from kerchief.control.limits import WristLimits
from kerchief.control.motor_loop import ControllerConfig, MotorLoop
from kerchief.control.protocol import WristProtocol
from kerchief.control.simulated_wrist import SimulatedWrist, WristDynamics
from kerchief.control.strategies import Strategy
from kerchief.errors import KerchiefError, SafetyStop
from kerchief.twin.config import TwinCan
from kerchief.types import WristGeometry

QUEUE_FRAMES = 8
MakeController = Callable[
    [can.BusABC, WristProtocol, WristGeometry, int], MotorLoop
]  # how far the control process may run ahead of the camera


@dataclass
class ControlPacket:
    ticks: np.ndarray  # (m, 3): t_s since start, alpha_rad, beta_rad (true joint angles)
    messages: list[can.Message]
    can_dropped: int
    safety_stop: str | None
    controller: dict  # the controller's limit counts so far (MotorLoop.limit_counts)


class _TappedBus:
    """A bus that also keeps what it sent: capturing without a third virtual bus saves a
    deep copy of every message (python-can's virtual bus copies per receiver)."""

    def __init__(self, bus: can.BusABC, sent: list[can.Message]) -> None:
        self._bus, self._sent = bus, sent

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        self._sent.append(msg)  # the receiver got its own copy, so this one is ours

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


def control_packets(
    strategy: Strategy,
    geometry: WristGeometry,
    seed: int,
    start_host_ns: int,
    frame_period_ns: int,
    n_frames: int,
    can_cfg: TwinCan,
    dynamics: WristDynamics | None = None,
    protocol: WristProtocol | None = None,
    limits: WristLimits | None = None,
    controller: ControllerConfig | None = None,
    make_controller: MakeController | None = None,
) -> Iterator[ControlPacket]:
    """``protocol``, ``limits``, ``controller``: the rig's (None: kerchief's defaults).
    ``make_controller(bus, protocol, geometry, start_t_ns)``: the controller to run (default:
    the hierarchical controller on ``strategy``); the caller may steer it between packets."""
    rng_can = np.random.default_rng([seed, 12])
    ctrl_bus, wrist_bus = virtual_buses(2)
    sent: list[can.Message] = []
    protocol = protocol or WristProtocol()
    wrist = SimulatedWrist(
        _TappedBus(wrist_bus, sent), protocol, geometry, dynamics, seed=seed,
        start_t_ns=start_host_ns,
    )  # fmt: skip
    if make_controller is None:
        ctrl: MotorLoop = HierarchicalController(
            strategy, _TappedBus(ctrl_bus, sent), protocol, geometry, limits, controller,
            start_t_ns=start_host_ns,
        )  # fmt: skip
    else:
        ctrl = make_controller(_TappedBus(ctrl_bus, sent), protocol, geometry, start_host_ns)
    dt_ns = round(1e9 / ctrl.config.rate_hz)
    latency_ns = round(can_cfg.latency_ms * 1e6)
    jitter_ns = can_cfg.jitter_ms * 1e6
    tick, last_can_ns, stop = 0, -1, None
    try:
        for k in range(n_frames):
            t_k = k * frame_period_ns
            ticks, msgs, dropped = [], [], 0
            while tick <= t_k + dt_ns:  # one tick past the frame, so it can be interpolated
                wrist.advance_to(tick)
                if stop is None:
                    try:
                        ctrl.step(tick)
                    except SafetyStop as exc:
                        stop = str(exc)
                for msg in sent:
                    if rng_can.random() < can_cfg.drop_probability:
                        dropped += 1
                        continue
                    rec = round(msg.timestamp * 1e9) + latency_ns
                    rec += round(abs(rng_can.normal(0.0, jitter_ns)))
                    last_can_ns = max(rec, last_can_ns + 1000)  # capture is in order
                    msg.timestamp = last_can_ns / 1e9
                    msg.channel = None
                    msg.is_rx = True  # as the capture saw it
                    msgs.append(msg)
                sent.clear()
                ticks.append((tick / 1e9, *wrist.joint_angles_rad()))
                tick += dt_ns
            yield ControlPacket(
                np.array(ticks).reshape(-1, 3), msgs, dropped, stop, ctrl.limit_counts()
            )
    finally:
        ctrl_bus.shutdown()
        wrist_bus.shutdown()


def _put(q, item, parent_pid: int) -> bool:
    """Put, but give up when the parent is gone (a SIGKILLed recorder must leave no orphan)."""
    while True:
        try:
            q.put(item, timeout=0.5)
            return True
        except queue.Full:
            if os.getppid() != parent_pid:
                return False


def _worker(q, args, parent_pid: int) -> None:
    # Ctrl-C reaches the whole process group; only the parent decides how to stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        for packet in control_packets(*args):
            if not _put(q, packet, parent_pid):
                return
        _put(q, None, parent_pid)
    except KerchiefError as exc:  # the user's error: the parent raises it as it is
        _put(q, exc, parent_pid)
    except BaseException as exc:  # report, don't hang the parent
        _put(
            q, RuntimeError(f"twin control process failed: {type(exc).__name__}: {exc}"), parent_pid
        )


def control_packets_in_process(*args) -> Iterator[ControlPacket]:
    """:func:`control_packets` in a forked child process (same arguments, same packets)."""
    ctx = mp.get_context("fork")
    q = ctx.Queue(maxsize=QUEUE_FRAMES)
    proc = ctx.Process(target=_worker, args=(q, args, os.getpid()), daemon=True)
    proc.start()
    try:
        while True:
            try:
                item = q.get(timeout=1.0)
            except queue.Empty:
                if not proc.is_alive():
                    raise RuntimeError(
                        f"twin control process ended unexpectedly (exit code {proc.exitcode})"
                    ) from None
                continue
            if item is None:
                return
            if isinstance(item, Exception):
                raise item
            yield item
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(timeout=2)
