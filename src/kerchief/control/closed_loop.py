"""Run the controller against the simulated wrist over a python-can virtual bus.

Simulated time, deterministic for a seed: each control cycle the wrist integrates up to
t and sends its frames stamped t, then the controller reads them and sends its commands
stamped t. A third bus on the same virtual channel taps all traffic, which is optionally
written to a python-can log (``.blf``, ``.asc``, ... by suffix, via ``can.Logger``) and is
decoded back (:func:`decode_wrist_log`) for the fingertip tracking figures, so the numbers
come from exactly what went over the bus.
"""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import can

from kerchief.control.controller import ControllerConfig, HierarchicalController
from kerchief.control.limits import WristLimits
from kerchief.control.protocol import ProtocolConfig, WristProtocol
from kerchief.control.simulated_wrist import SimulatedWrist, WristDynamics
from kerchief.control.strategies import Strategy
from kerchief.control.wrist_log import WristLog, decode_wrist_log, fingertip_tracking
from kerchief.errors import ConfigError, SafetyStop
from kerchief.types import WristGeometry

MAX_DURATION_S = 3600.0


@dataclass
class RunResult:
    commands_sent: int
    encoder_frames: int
    clamped: int
    clamp_counts: dict[str, int]
    tracking_rmse_mm: float
    tracking_r2: float
    tracking_samples: int
    cycles: int
    duration_s: float
    switched_to_low_level_s: float | None
    fallbacks: int
    safety_stop: str | None
    decode: dict
    log_path: str | None
    log: WristLog | None = field(default=None, repr=False)
    messages: list[can.Message] | None = field(default=None, repr=False)

    def summary(self) -> dict:
        """The JSON-able figures (no log, no messages)."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("log", "messages")}
        return out


def virtual_buses(n: int, channel: str | None = None) -> list[can.BusABC]:
    """``n`` python-can virtual buses on one fresh channel; each sees the others' frames."""
    # no trailing digits: BLF writers read them as a channel number (and overflow on a uuid)
    name = channel or f"kerchief-{uuid.uuid4().hex}-wrist"
    return [can.Bus(interface="virtual", channel=name, preserve_timestamps=True) for _ in range(n)]


def run_closed_loop(
    strategy: Strategy,
    duration_s: float,
    *,
    geometry: WristGeometry | None = None,
    limits: WristLimits | None = None,
    controller_config: ControllerConfig | None = None,
    dynamics: WristDynamics | None = None,
    protocol_config: ProtocolConfig | None = None,
    seed: int = 0,
    log_path: str | Path | None = None,
    start_t_ns: int = 0,
    keep_messages: bool = False,
) -> RunResult:
    """Controller + simulated wrist for ``duration_s`` of simulated time.

    A safety stop ends the run early; it is reported in ``safety_stop`` (not raised) so the
    caller still gets the counters and the log up to that moment.
    """
    if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_DURATION_S):
        raise ConfigError(f"duration_s must be in (0, {MAX_DURATION_S}], got {duration_s!r}")
    if isinstance(start_t_ns, bool) or not isinstance(start_t_ns, int) or start_t_ns < 0:
        raise ConfigError(f"start_t_ns must be a non-negative integer, got {start_t_ns!r}")
    g = geometry or WristGeometry()
    cfg = controller_config or ControllerConfig()
    protocol = WristProtocol(protocol_config)
    ctrl_bus, wrist_bus, tap = virtual_buses(3)
    logger = None
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        try:
            logger = can.Logger(str(log_path))
        except ValueError as exc:
            raise ConfigError(f"cannot log CAN traffic to {log_path}: {exc}") from None
    messages: list[can.Message] = []
    stop_reason = None
    try:
        wrist = SimulatedWrist(
            wrist_bus,
            protocol,
            g,
            dynamics,
            seed=seed,
            start_t_ns=start_t_ns,
            motor_zero_rev=cfg.motor_zero_rev,
        )
        controller = HierarchicalController(
            strategy, ctrl_bus, protocol, g, limits, cfg, start_t_ns=start_t_ns
        )
        dt_ns = round(1e9 / cfg.rate_hz)
        steps = round(duration_s * 1e9 / dt_ns)
        for k in range(steps + 1):
            t_ns = k * dt_ns
            wrist.advance_to(t_ns)
            try:
                controller.step(t_ns)
            except SafetyStop as exc:
                stop_reason = str(exc)
            while (msg := tap.recv(timeout=0)) is not None:
                messages.append(msg)
                if logger is not None:
                    logger.on_message_received(msg)
            if stop_reason is not None:
                break
    finally:
        if logger is not None:
            logger.stop()
        for bus in (ctrl_bus, wrist_bus, tap):
            bus.shutdown()
    log = decode_wrist_log(messages, protocol, g, motor_zero_rev=cfg.motor_zero_rev)
    tracking = fingertip_tracking(log, g)
    return RunResult(
        commands_sent=controller.commands_sent,
        encoder_frames=controller.encoder_frames,
        clamped=controller.counters.commands_clipped,
        clamp_counts=dict(controller.counters.by_limit),
        tracking_rmse_mm=tracking["tracking_rmse_mm"],
        tracking_r2=tracking["tracking_r2"],
        tracking_samples=tracking["samples"],
        cycles=controller.cycles,
        duration_s=wrist.t_ns / 1e9,
        switched_to_low_level_s=controller.switched_at_s,
        fallbacks=controller.fallbacks,
        safety_stop=stop_reason,
        decode=log.stats.as_dict(),
        log_path=None if log_path is None else str(log_path),
        log=log,
        messages=messages if keep_messages else None,
    )
