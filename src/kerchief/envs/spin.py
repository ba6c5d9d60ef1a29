"""``kerchief/Spin-v0``: the synthetic twin as a gymnasium environment, measured as sessions are.

One step is one camera frame (the twin's fps, 30 by default), so a policy trained on a
``kerchief export lerobot`` dataset runs here with no remapping:

* action: ``motor_cmd_1_rev, motor_cmd_2_rev``, the export's ``action`` (motor position
  commands, rev, about the motor zero). The wrist follows it at 500 Hz through
  :class:`~kerchief.control.follower.CommandFollower`: the command moves along the arc
  from the previous action and arrives at the next frame, and passes every wrist limit
  (tendon travel, motor velocity and acceleration), clipped and counted in ``info``. A
  non-finite action keeps the previous one (counted).
* observation: ``observation.images.color`` (the colour frame as its session stores it,
  JPEG and all, H x W x 3 uint8, the export's size) and ``observation.state`` (the export's names, :data:`STATE_COLUMNS`), decoded from
  the CAN traffic as ``kerchief live`` decodes it, at the frame's time. Before the first
  wrist sample the state holds the newest one (``info["state_filled"]``).
* reward: the frame's unfolding as the one measuring stage (:func:`~kerchief.stage.measure.
  measure_frames`, the classical segmenter) measures it; 0 where the frame has no usable
  area. The twin's truth is in ``info`` (``truth_unfolding``), never in the reward.
* an episode is truncated after ``duration_s``; it terminates on a wrist safety stop.

``reset(seed=S)`` runs the twin with seed S (cloth, camera noise, wrist, CAN faults), so the
same seed and the same commands give the same episode. ``reset(options={"session_dir": DIR,
"policy": NAME})`` also writes the episode as a twin session (frames, CAN log, truth/) that
``kerchief process``, ``report`` and ``export`` read like any recording.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from kerchief.capture.manifest import SessionManifest, StrategyModel
from kerchief.capture.session_writer import as_stored
from kerchief.control.follower import CommandFollower
from kerchief.control.limits import WristLimits
from kerchief.datasets.lerobot_format import ACTION_COLUMNS, COLOR_KEY, STATE_COLUMNS, STATE_KEY
from kerchief.errors import ConfigError
from kerchief.live.stage import LiveContext
from kerchief.sim import SimParams
from kerchief.stage.measure import Calibration, measure_frames
from kerchief.stage.options import ProcessOptions
from kerchief.stage.sim_model import sim_model
from kerchief.stage.timeline import SessionTimeline
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import MAX_TWIN_DURATION_S, TwinResult, TwinRun, TwinStep
from kerchief.types import Frame, WristGeometry

ENV_ID = "kerchief/Spin-v0"
UNUSABLE_FLAGS = ("empty_mask", "no_valid_depth")  # as process: such a frame has no area


def cloth_params(sim_params: Any) -> SimParams:
    """The twin's cloth: the reference scene, a fit (``kerchief sim fit``'s fit.json path or
    its object, as ``--sim-params`` elsewhere) or a :class:`SimParams`."""
    if sim_params is None:
        return SimParams()
    if isinstance(sim_params, SimParams):
        return sim_params
    return SimParams().with_(**sim_model(sim_params)["params"])


class _Inbox:
    """Frames handed to the measuring stage one at a time."""

    def __init__(self) -> None:
        self.frames: deque[Frame] = deque()

    def __iter__(self) -> Iterator[Frame]:
        while True:
            if not self.frames:
                raise RuntimeError("the measuring stage asked for a frame it was not given")
            yield self.frames.popleft()


class SpinEnv(gym.Env):
    """The handkerchief-spinning twin; see the module docstring for spaces and reward."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        duration_s: float = 10.0,
        width: int = 640,
        height: int = 480,
        sim_params: Any = None,
        render_mode: str | None = "rgb_array",
        twin_config: TwinConfig | None = None,
        limits: WristLimits | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode {render_mode!r}: kerchief/Spin-v0 renders rgb_array")
        if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_TWIN_DURATION_S):
            raise ConfigError(f"duration_s must be in (0, {MAX_TWIN_DURATION_S}], got {duration_s}")
        base = twin_config or TwinConfig()
        camera = TwinCamera(**{**base.camera.__dict__, "width": int(width), "height": int(height)})
        self.config = TwinConfig(**{**base.__dict__, "camera": camera, "realtime": False,
                                    "control_process": False})  # fmt: skip
        self.duration_s = float(duration_s)
        self.params = cloth_params(sim_params)
        self.limits = limits or WristLimits()
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": camera.fps}
        travel_rev = self.limits.tendon_travel_m / (2 * math.pi * WristGeometry().spool_radius_m)
        self.action_space = gym.spaces.Box(-travel_rev, travel_rev, (len(ACTION_COLUMNS),),
                                           np.float32)  # fmt: skip
        self.observation_space = gym.spaces.Dict({
            COLOR_KEY: gym.spaces.Box(0, 255, (camera.height, camera.width, 3), np.uint8),
            STATE_KEY: gym.spaces.Box(-np.inf, np.inf, (len(STATE_COLUMNS),), np.float32),
        })  # fmt: skip
        self.action_names, self.state_names = ACTION_COLUMNS, STATE_COLUMNS
        self._run: TwinRun | None = None
        self._recorder = None
        self.last_session: dict | None = None  # the last recorded episode's counts

    # -- episode --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._end_episode()
        options = dict(options or {})
        unknown = sorted(set(options) - {"session_dir", "policy"})
        if unknown:
            raise ConfigError(
                f"reset options {unknown}: kerchief/Spin-v0 takes session_dir, policy"
            )
        twin_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._run = run = TwinRun("accel", self.duration_s, twin_seed, self.config,
                                  sim_params=self.params, make_controller=self._follower)  # fmt: skip
        self.seed_used = twin_seed
        self.manifest = self._manifest(run, str(options.get("policy") or "policy"))
        self._steps = run.steps()
        self._k = 0
        self._non_finite = 0
        calibration = Calibration.from_manifest(self.manifest)
        self._wrist = SessionTimeline(run.geometry, latency_ns=calibration.latency_ns)
        self._inbox = _Inbox()
        context = LiveContext(self._wrist, wait=False)  # the next CAN comes after the action
        self._records = measure_frames(self._inbox, context, calibration,
                                       ProcessOptions(simulate=False),
                                       workers=0)  # fmt: skip  # no read-ahead
        self._color_format = self.manifest.camera.color_format
        self._image = np.zeros(self.observation_space[COLOR_KEY].shape, np.uint8)
        self._t_ns = None
        self._reward = 0.0
        if options.get("session_dir") is not None:
            from kerchief.twin.recorder import TwinRecorder

            self._recorder = TwinRecorder(Path(options["session_dir"]), run, manifest=self.manifest)
            self._recorder.__enter__()
        obs, _, info = self._observe(next(self._steps))
        return obs, info

    def step(self, action):
        if self._run is None or self._steps is None:
            raise ConfigError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (len(ACTION_COLUMNS),):
            raise ConfigError(
                f"an action is {len(ACTION_COLUMNS)} numbers {ACTION_COLUMNS}, got {a.shape}"
            )
        period = self._run.frame_period_ns
        if np.all(np.isfinite(a)):
            self._ctrl.command((float(a[0]), float(a[1])), (self._k + 1) * period)
        else:
            self._non_finite += 1
        self._k += 1
        obs, reward, info = self._observe(next(self._steps))
        terminated = self._run.safety_stop is not None
        truncated = self._k >= self._run.n_frames - 1
        if terminated or truncated:
            self._end_episode()
        return obs, reward, terminated, truncated, info

    def render(self):
        return self._image.copy() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self._end_episode()

    # -- internals ------------------------------------------------------------------------------
    def _follower(self, bus, protocol, geometry, start_t_ns: int) -> CommandFollower:
        self._ctrl = CommandFollower(bus, protocol, geometry, self.limits, start_t_ns=start_t_ns)
        return self._ctrl

    def _manifest(self, run: TwinRun, policy: str) -> SessionManifest:
        m = run.manifest()
        extra = {**m.extra, "env": {"id": ENV_ID, "policy": policy, "duration_s": self.duration_s}}
        return m.model_copy(update={"strategy": StrategyModel(name=policy), "extra": extra})

    def _observe(self, step: TwinStep) -> tuple[dict, float, dict]:
        self._wrist.push_batch(step.can_messages)  # a control step's frames at once
        if self._recorder is not None:
            self._recorder.add(step)
        measured = False
        if step.frame is not None:  # the frame as its session stores it (JPEG is lossy)
            frame = replace(step.frame, color=as_stored(step.frame.color, self._color_format))
            self._inbox.frames.append(frame)
            record = next(self._records)
            self._image, self._t_ns = frame.color, int(record.values["t_ns"])
            u, flags = float(record.values["unfolding"]), str(record.values["flags"])
            measured = math.isfinite(u) and not any(f in flags for f in UNUSABLE_FLAGS)
            self._reward = u if measured else 0.0
        elif self._t_ns is not None:  # a dropped frame: the last image, the state now
            self._t_ns += self._run.frame_period_ns
        state, filled = self._state()
        counters = self._ctrl.counters.as_dict() if hasattr(self, "_ctrl") else {}
        info = {
            "t_s": (int(step.truth["exposure_t_ns"]) - self._run.start_host_ns) * 1e-9,
            "frame_delivered": step.frame is not None,
            "measured": measured,
            "truth_unfolding": float(step.truth["unfolding"]),
            "truth_area_m2": float(step.truth["area_m2"]),
            "truth_beta_rad": float(step.truth["beta_rad"]),
            "state_filled": filled,
            "commands_clipped": int(counters.get("commands_clipped", 0)),
            "clip_counts": {k: int(v) for k, v in counters.items() if k != "commands_clipped"},
            "actions_non_finite": self._non_finite,
            "safety_stop": self._run.safety_stop,
        }
        obs = {COLOR_KEY: self._image.copy(), STATE_KEY: state}
        return obs, float(self._reward), info

    def _state(self) -> tuple[np.ndarray, bool]:
        values = self._wrist.signals_at(self._t_ns)[0] if self._t_ns is not None else {}
        state = np.array([values.get(c, math.nan) for c in STATE_COLUMNS], dtype=np.float64)
        filled = not np.all(np.isfinite(state))
        if filled:  # before the first wrist sample: the newest one, else the rest pose
            t_newest = self._wrist.newest_row_ns()
            newest = self._wrist.signals_at(t_newest)[0] if t_newest is not None else {}
            held = np.array([newest.get(c, 0.0) for c in STATE_COLUMNS], dtype=np.float64)
            state = np.where(np.isfinite(state), state, np.nan_to_num(held, nan=0.0))
        return state.astype(np.float32), filled

    def _end_episode(self) -> None:
        if getattr(self, "_steps", None) is not None:
            self._steps.close()
            self._steps = None
        if self._recorder is not None:
            rec, self._recorder = self._recorder, None
            try:
                result = TwinResult(str(rec.out_dir), 0, 0, 0, 0, 0.0, 0.0)
                self.last_session = rec.finish(result)
            finally:
                rec.__exit__(None, None, None)
