"""The scripted baseline: the paper's accelerating spin as a policy over ``kerchief/Spin-v0``.

It asks for what the hierarchical controller asks for on ``kerchief record --strategy
accel``: the approach from the pose the wrist starts in (a smooth-step in tendon space),
then the strategy's R(t), phi(t) as joint angles (:func:`~kerchief.control.controller.
strategy_reference`), as motor positions. Each action is the command for the time it
arrives (the next frame: the environment's follower reaches an action one frame after it
is given). Like the controller's high level it corrects the bend from the joint encoders
(``observation.state``): a bounded integral of the bend error, at the frame rate, makes up
for the tendons' compliance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from kerchief.control.controller import ControllerConfig, strategy_reference
from kerchief.control.kinematics import (
    joints_from_encoder_angles,
    motor_revolutions_from_joints,
    tendon_from_motor_revolutions,
)
from kerchief.control.limits import WristLimits
from kerchief.control.strategies import Strategy, make_strategy
from kerchief.datasets.lerobot_format import STATE_COLUMNS, STATE_KEY
from kerchief.types import WristGeometry

_J1, _J2 = STATE_COLUMNS.index("joint_1_rad"), STATE_COLUMNS.index("joint_2_rad")
_M1, _M2 = STATE_COLUMNS.index("motor_pos_1_rev"), STATE_COLUMNS.index("motor_pos_2_rev")


@dataclass
class ScriptedSpin:
    """``act(observation) -> action`` once per frame; ``reset()`` before each episode."""

    strategy: Strategy
    fps: float = 30.0
    geometry: WristGeometry = field(default_factory=WristGeometry)
    limits: WristLimits = field(default_factory=WristLimits)
    config: ControllerConfig = field(default_factory=ControllerConfig)

    @classmethod
    def named(cls, name: str = "accel", fps: float = 30.0, **params: float) -> ScriptedSpin:
        return cls(make_strategy(name, **params), fps)

    @property
    def name(self) -> str:
        return f"scripted-{self.strategy.name}"

    def reset(self) -> None:
        self._k = 0
        self._l_start: tuple[float, float] | None = None
        self._beta_corr = 0.0

    def act(self, observation: dict) -> np.ndarray:
        if not hasattr(self, "_k"):
            self.reset()
        state = np.asarray(observation[STATE_KEY], dtype=float)
        g, cfg = self.geometry, self.config
        if self._l_start is None:  # the pose the wrist starts in
            l_r = tendon_from_motor_revolutions(state[_M1] - cfg.motor_zero_rev[0], g)
            l_p = tendon_from_motor_revolutions(state[_M2] - cfg.motor_zero_rev[1], g)
            self._l_start = (float(l_r), float(l_p))
        t_now = self._k / self.fps
        self._k += 1
        tau_now = t_now - cfg.approach_s
        if tau_now >= 0:  # bend error at this frame, as the controller's high level corrects it
            _, beta_ref, _ = strategy_reference(self.strategy, tau_now, g, self.limits.beta_max_rad,
                                                self._l_start, cfg.approach_s)  # fmt: skip
            _, beta_meas = joints_from_encoder_angles(state[_J1], state[_J2])
            cap = math.radians(cfg.beta_correction_max_deg)
            self._beta_corr += cfg.polar_gain_per_s * (beta_ref - float(beta_meas)) / self.fps
            self._beta_corr = min(max(self._beta_corr, -cap), cap)
        tau = self._k / self.fps - cfg.approach_s  # when this action arrives
        alpha, beta, _ = strategy_reference(self.strategy, tau, g, self.limits.beta_max_rad,
                                            self._l_start, cfg.approach_s)  # fmt: skip
        if tau >= 0:
            beta = min(max(beta + self._beta_corr, 0.0), self.limits.beta_max_rad)
        m1, m2 = motor_revolutions_from_joints(alpha, beta, g)
        zero = cfg.motor_zero_rev
        return np.array([zero[0] + float(m1), zero[1] + float(m2)], dtype=np.float32)
