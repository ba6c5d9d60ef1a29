"""CAN traffic of a ramped spin, as the controller and the wrist send it (test input)."""

from __future__ import annotations

import math

import can
import numpy as np

from kerchief.control.kinematics import encoder_angles_rad
from kerchief.control.protocol import WristProtocol


def wrist_messages(t_s: np.ndarray, t0_ns: int) -> list[can.Message]:
    """A command and an encoder frame at each time of ``t_s`` (seconds after ``t0_ns``)."""
    proto = WristProtocol()
    out = []
    for t in t_s:
        alpha = 2 * math.pi * (1.0 * t + 1.5 * t * t)
        beta = math.radians(3.0 + 9.0 * min(t, 1.0))
        stamp = (t0_ns + round(t * 1e9)) / 1e9
        out.append(proto.encode({"cmd_alpha": math.remainder(alpha, 2 * math.pi),
                                 "cmd_beta": beta}, stamp))  # fmt: skip
        q1, q2 = encoder_angles_rad(alpha, beta)
        out.append(proto.encode({"joint_1": float(q1), "joint_2": float(q2)}, stamp))
    return out
