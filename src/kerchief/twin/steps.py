"""What one twin run yields per camera frame, and what a recorded run reports."""

from __future__ import annotations

from dataclasses import dataclass, field

import can
import numpy as np

from kerchief.types import Frame


@dataclass
class TwinStep:
    """One camera frame of the twin: the frame (None if the camera dropped it) and truth."""

    frame: Frame | None
    truth: dict
    mask: np.ndarray
    can_messages: list[can.Message]
    positions_m: np.ndarray


@dataclass
class TwinResult:
    out_dir: str
    frames_written: int
    frames_dropped: int
    can_messages_written: int
    can_messages_dropped: int
    duration_s: float
    wall_s: float
    safety_stop: str | None = None
    interrupted: bool = False
    controller: dict = field(default_factory=dict)  # limit clamps and saturated cycles
    truth: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dict(self.__dict__)
