"""Controller and CAN throughput, measured side by side in one run.

Prints: closed-loop cycles/s (controller + simulated wrist + bus, simulated time) and its
speed-up over real time at 500 Hz; CAN encode and decode messages/s through the wrist
protocol (cantools); wrist-log decoding messages/s.
"""

from __future__ import annotations

import time

from kerchief.control.axis_sweep import make_wrist_strategy
from kerchief.control.closed_loop import run_closed_loop
from kerchief.control.protocol import WristProtocol
from kerchief.control.wrist_log import decode_wrist_log


def main() -> None:
    t = time.perf_counter()
    result = run_closed_loop(make_wrist_strategy("accel"), 4.0, keep_messages=True)
    loop_s = time.perf_counter() - t
    cycles_per_s = result.cycles / loop_s
    print(
        f"closed loop: {cycles_per_s:,.0f} cycles/s ({cycles_per_s / 500:.1f}x real time at 500 Hz)"
    )

    proto = WristProtocol()
    n = 20000
    t = time.perf_counter()
    msgs = [
        proto.encode({"motor_cmd_1": 0.1 * i / n, "motor_vel_ff_1": 1.0}, i * 1e-3)
        for i in range(n)
    ]
    enc_s = time.perf_counter() - t
    t = time.perf_counter()
    for m in msgs:
        proto.decode(m)
    dec_s = time.perf_counter() - t
    print(f"CAN encode: {n / enc_s:,.0f} msg/s; decode: {n / dec_s:,.0f} msg/s")

    t = time.perf_counter()
    decode_wrist_log(result.messages, proto)
    log_s = time.perf_counter() - t
    print(f"wrist log decode: {len(result.messages) / log_s:,.0f} msg/s")


if __name__ == "__main__":
    main()
