"""The synthetic twin: controller + simulated wrist + cloth simulator + camera, in lockstep.

Every control cycle (the rig's rate, 500 Hz by default) the simulated wrist integrates and answers on a python-can
virtual bus and the controller (issue 2's :mod:`kerchief.control`) sends its commands; a
tap on the bus records the traffic, with capture latency, jitter and drops. Every camera
frame the cloth (:mod:`kerchief.sim`) is advanced over the frame interval, driven by the
fingertip path the wrist actually followed, then rendered by a pinhole camera on the spin
axis and its depth sensor beside it (:mod:`kerchief.twin.sensor`, a D435-like rig: own
intrinsics, ~15 mm baseline, depth exposed ``depth_offset_ms`` before colour, in its own
frame, with stereo artefacts), see :mod:`kerchief.twin.render`. The result is an ordinary
session folder plus ``truth/`` (see docs/sessions.md for every column; truth is the
colour camera's, noise-free). All randomness is seeded.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np

from kerchief.capture.manifest import (
    CameraModel,
    ClockModel,
    HandkerchiefModel,
    SessionManifest,
    StrategyModel,
    WristGeometryModel,
)
from kerchief.capture.rig import Rig
from kerchief.control.kinematics import fingertip_position_m
from kerchief.control.strategies import Strategy, make_strategy
from kerchief.errors import ConfigError
from kerchief.pacing import Pacer
from kerchief.sim.drive import SampledDrive, sample_drive
from kerchief.sim.kernel_numba import pack_params
from kerchief.sim.params import SimParams
from kerchief.sim.rollout import initial_state, run_kernel
from kerchief.sim.unfolding import FOLDED_OVERLAP_FRACTION, fan_union_area, plane_fan
from kerchief.twin.config import TwinConfig
from kerchief.twin.control import (
    MakeController,
    control_packets,
    control_packets_in_process,
)
from kerchief.twin.render import NoiseBank, SceneShader, fan_attributes, fan_triangles, rasterize
from kerchief.twin.sensor import DepthSensor, SensorPair, background_image
from kerchief.twin.steps import TwinResult, TwinStep
from kerchief.types import Frame, WristGeometry

MAX_TWIN_DURATION_S = 3600.0


def _strategy(strategy: str | Strategy, params: dict | None) -> Strategy:
    if isinstance(strategy, Strategy):
        return strategy
    return make_strategy(str(strategy), **(params or {}))


class TwinRun:
    """The twin as a stream of :class:`TwinStep` (host times on ``start_host_ns``'s clock)."""

    def __init__(
        self,
        strategy: str | Strategy = "accel",
        duration_s: float = 3.0,
        seed: int = 0,
        config: TwinConfig | None = None,
        geometry: WristGeometry | None = None,
        sim_params: SimParams | None = None,
        strategy_params: dict | None = None,
        rig: Rig | None = None,
        make_controller: MakeController | None = None,
    ) -> None:
        """``rig``: the twin built as the rig describes it — its wrist geometry, cloth tip
        radius, CAN protocol, controller limits and rate, colour size, frame rate and depth
        units (``geometry`` and ``sim_params``, when given, win)."""
        self.loaded_rig = rig
        # another controller than the strategy's (e.g. a policy's follower), run in-process
        self.make_controller = make_controller
        if not (math.isfinite(duration_s) and 0 < duration_s <= MAX_TWIN_DURATION_S):
            raise ConfigError(
                f"duration_s must be in (0, {MAX_TWIN_DURATION_S}], got {duration_s!r}"
            )
        self.strategy = _strategy(strategy, strategy_params)
        self.duration_s = float(duration_s)
        self.seed = int(seed)
        self.config = config or TwinConfig()
        self.geometry = geometry or (rig.geometry() if rig else WristGeometry())
        self.params = sim_params or (rig.sim_params() if rig else SimParams())
        if rig is not None:
            rig.check_twin(self.params)
            c = rig.camera  # the rig's colour size, rate and depth units (the D435's optics)
            camera = replace(self.config.camera, width=c.width, height=c.height, fps=c.fps,
                             depth_scale_m=c.depth_units_m)  # fmt: skip
            self.config = replace(self.config, camera=camera)
        cam = self.config.camera
        self.sensors = SensorPair(cam)
        self.camera = CameraModel(
            model="kerchief synthetic twin (D435-like rig)", serial=f"twin-seed-{self.seed}",
            fps=cam.fps, color=self.sensors.color, depth=self.sensors.depth,
            depth_scale_m=cam.depth_scale_m, depth_to_color=self.sensors.extrinsics,
            depth_registered=False, color_format=cam.color_format,
            latency_ms=self.config.clock.latency_min_ms,
        )  # fmt: skip
        self.start_host_ns = (
            time.time_ns() if self.config.start_host_ns is None else int(self.config.start_host_ns)
        )
        self.frame_period_ns = round(1e9 / cam.fps)
        self.n_frames = max(1, int(self.duration_s * cam.fps + 1e-9))
        self.safety_stop: str | None = None
        self.can_dropped = 0
        self.controller_counts: dict = {}  # the controller's limit clamps and saturations

    def manifest(self) -> SessionManifest:
        g = self.geometry
        clk = self.config.clock
        return SessionManifest(
            source="synthetic twin",
            camera=self.camera,
            wrist=WristGeometryModel(
                d_m=g.d_m,
                w_m=g.w_m,
                theta_rad=g.theta_rad,
                spool_radius_m=g.spool_radius_m,
                fingertip_offset_m=g.fingertip_offset_m,
            ),  # fmt: skip
            handkerchief=HandkerchiefModel(
                shape="octagonal_star (rendered as the particle model's 8-triangle fan)",
                tip_radius_m=self.params.tip_radius_m,
                unfolded_area_m2=self.params.unfolded_area_m2,
            ),
            strategy=StrategyModel(
                name=self.strategy.name,
                params={k: float(v) for k, v in self.strategy.to_dict().items() if k != "name"},
            ),
            clock=ClockModel(
                host_clock="twin host clock (ns), starts at start_host_ns",
                camera_clock=f"twin camera clock, {clk.drift_ppm} ppm slow, starts at {clk.device_start_ns}",
                can_clock="twin host clock at simulated CAN reception",
                notes="true clock mapping in truth/clock.json",
            ),
            extra={
                "twin": {**self.config.to_dict(), "sim_params": self.cloth_settings()},
                "seed": self.seed,
            },
        )

    def cloth_settings(self) -> dict:
        """The twin cloth's SimParams fields that differ from the reference scene."""
        ref = SimParams().to_dict()
        return {k: v for k, v in self.params.to_dict().items() if v != ref[k]}

    # -- clocks ------------------------------------------------------------------------------
    def clock_truth(self) -> dict:
        clk = self.config.clock
        lat = round(clk.latency_min_ms * 1e6)
        return {
            "ref_device_ns": clk.device_start_ns,
            "ref_host_ns": self.start_host_ns + lat,
            "offset_ns": self.start_host_ns + lat - clk.device_start_ns,
            "drift_ppm": clk.drift_ppm,
            "latency_min_ns": lat,
            "jitter_mean_ns": round(clk.jitter_mean_ms * 1e6),
            "late_fraction": clk.late_fraction,
            "late_ns": round(clk.late_ms * 1e6),
            "frame_period_ns": self.frame_period_ns,
            "mapping": "arrival >= ref_host_ns + (device - ref_device_ns) * (1 + drift_ppm 1e-6); "
            "exposure = that - latency_min_ns",
            "can": {
                "latency_ns": round(self.config.can.latency_ms * 1e6),
                "jitter_ns": round(self.config.can.jitter_ms * 1e6),
                "drop_probability": self.config.can.drop_probability,
            },
        }

    def _device_ns(self, t_rel_ns: int) -> int:
        drift = self.config.clock.drift_ppm * 1e-6
        return self.config.clock.device_start_ns + round(t_rel_ns / (1.0 + drift))

    # -- the lockstep loop -------------------------------------------------------------------
    def steps(self) -> Iterator[TwinStep]:
        cfg, p, g = self.config, self.params, self.geometry
        rng_clock = np.random.default_rng([self.seed, 11])
        r = self.loaded_rig
        args = (self.strategy, g, self.seed, self.start_host_ns, self.frame_period_ns,
                self.n_frames, cfg.can, cfg.wrist, r and r.protocol(), r and r.limits(),
                r and r.controller_config())  # fmt: skip
        if self.make_controller is not None:  # steered between frames: same process
            packets = control_packets(*args, make_controller=self.make_controller)
        elif cfg.control_process:
            packets = control_packets_in_process(*args)
        else:
            packets = control_packets(*args)
        z0 = g.d_m + g.fingertip_offset_m
        history = np.zeros((0, 3))
        x, v = initial_state(
            p, SampledDrive.from_arrays([0.0, 1.0], np.zeros((2, 3))), self.seed, cfg.sim_backend
        )
        x, v = np.array(x), np.array(v)
        n_sub = max(1, round(self.frame_period_ns / 1e9 / p.substep_s))
        h = self.frame_period_ns / 1e9 / n_sub
        prm = pack_params(p, h)
        k_cam = self.camera.color
        self._noise = NoiseBank(k_cam.height, k_cam.width, self.seed)
        scene = cfg.scene
        self._shader = SceneShader(scene, background_image(scene, k_cam, self.seed), self._noise,
                                   cfg.camera.color_noise_sigma)  # fmt: skip
        self.depth_sensor = DepthSensor(self.sensors, cfg.camera, scene, self.seed)
        # the depth sensor exposes this many sub-steps before the colour camera
        n_early = min(n_sub - 1, round(cfg.camera.depth_offset_ms * 1e-3 / h))
        x_depth, contact_depth = x.copy(), None
        cam_offset = np.array([0.0, 0.0, cfg.camera.distance_m])
        last_arrival = -1
        for k, packet in enumerate(packets):
            t_k = k * self.frame_period_ns
            self.can_dropped += packet.can_dropped
            self.safety_stop = packet.safety_stop
            self.controller_counts = packet.controller
            history = np.vstack([history[-48:], packet.ticks])  # > one frame of ticks
            tips = fingertip_position_m(history[:, 1], history[:, 2], g)
            tips[:, 2] -= z0
            ts = history[:, 0]
            if k > 0:
                drive = SampledDrive.from_arrays(ts, tips)
                t_prev = (t_k - self.frame_period_ns) / 1e9
                arrays = sample_drive(p, drive, t_prev, n_sub, noise=False, substep_s=h)
                rec = np.array([n_sub - n_early, n_sub])
                states, _ = run_kernel(p, x, v, arrays, rec, backend=cfg.sim_backend, prm=prm)
                x_depth = states[0]
                contact_depth = arrays.contact_m[n_sub - n_early]
            s_k = t_k / 1e9
            alpha = float(np.interp(s_k, ts, np.unwrap(history[:, 1])))
            beta = float(np.interp(s_k, ts, history[:, 2]))
            tip_plane = np.array([np.interp(s_k, ts, tips[:, j]) for j in range(3)])
            contact = tip_plane @ p.basis
            if contact_depth is None:  # frame 0: nothing has moved yet
                x_depth, contact_depth = x.copy(), contact
            self._depth_state = (x_depth, contact_depth)
            yield self._camera_step(k, t_k, x, contact, alpha, beta, tip_plane, packet.messages,
                                    rng_clock, k_cam, cam_offset, last_arrival)  # fmt: skip
            if self._last_delivered is not None:
                last_arrival = self._last_delivered

    def _camera_step(self, k, t_k, x, contact, alpha, beta, tip_plane, msgs, rng, k_cam,
                     cam_offset, last_arrival) -> TwinStep:  # fmt: skip
        cfg, p = self.config, self.params
        tris = fan_triangles(contact, x, cam_offset)
        sc = cfg.scene
        attrs = fan_attributes(tris, p.material_xy_m, sc.light_dir, sc.ambient,
                               pattern=sc.pattern != "none")  # fmt: skip
        depth_m, tri_id, attr_img = rasterize(tris, k_cam, attrs)
        mask = tri_id >= 0
        zs = depth_m[mask].astype(np.float64)
        union, overlap = fan_union_area(*plane_fan(x, p.basis, contact))  # what is rendered
        area, overlap = float(union), float(overlap)
        clk = cfg.clock
        delay = rng.exponential(clk.jitter_mean_ms * 1e6) if clk.jitter_mean_ms > 0 else 0.0
        if rng.random() < clk.late_fraction:
            delay += clk.late_ms * 1e6 * rng.uniform(0.5, 1.5)
        dropped = rng.random() < clk.frame_drop_probability
        arrival = self.start_host_ns + t_k + round(clk.latency_min_ms * 1e6) + round(delay)
        arrival = max(arrival, last_arrival + 1000)  # frames arrive in order
        device = self._device_ns(t_k)
        frame = None
        self._last_delivered = None
        if not dropped:
            color = self._shader(tri_id, attr_img)
            x_d, contact_d = self._depth_state  # the cloth at the depth exposure
            depth = self.depth_sensor(fan_triangles(contact_d, x_d, cam_offset))
            frame = Frame(k, arrival, color, depth, device_t_ns=device)
            self._last_delivered = arrival
        truth = {
            "index": k,
            "delivered": int(not dropped),
            "exposure_t_ns": self.start_host_ns + t_k,
            "device_t_ns": device,
            "host_t_ns": arrival if not dropped else -1,
            "area_m2": area,
            "unfolding": area / p.unfolded_area_m2,
            "overlap_m2": overlap,
            "folded": int(overlap > FOLDED_OVERLAP_FRACTION * p.unfolded_area_m2),
            "silhouette_px": int(mask.sum()),
            "silhouette_area_m2": float(np.sum(zs * zs) / (k_cam.fx * k_cam.fy)),
            "median_depth_m": float(np.median(zs)) if zs.size else float("nan"),
            "alpha_rad": alpha,
            "beta_rad": beta,
            "fingertip_x_m": float(tip_plane[0]),
            "fingertip_y_m": float(tip_plane[1]),
            "fingertip_w_m": float(tip_plane[2]),
        }
        return TwinStep(frame, truth, mask, msgs, x.copy())


def record_twin_session(
    out_dir: str | os.PathLike,
    strategy: str | Strategy = "accel",
    duration_s: float = 3.0,
    seed: int = 0,
    config: TwinConfig | None = None,
    *,
    strategy_params: dict | None = None,
    geometry: WristGeometry | None = None,
    sim_params: SimParams | None = None,
    rig: Rig | None = None,
    progress=None,
    overwrite: bool = False,
) -> TwinResult:
    """Run the twin and write a session (plus ``truth/``) to ``out_dir``.

    ``progress(frames, can_messages, dropped_frames)`` is called after each frame.
    Ctrl-C (KeyboardInterrupt) ends the recording cleanly: everything up to that frame is
    written, ``interrupted`` is set in the result.
    """
    from kerchief.twin.recorder import TwinRecorder

    run = TwinRun(strategy, duration_s, seed, config, geometry, sim_params, strategy_params, rig)
    cfg = run.config
    wall0 = time.monotonic()
    pacer = Pacer(1.0 if cfg.realtime else 0.0)
    result = TwinResult(str(out_dir), 0, 0, 0, 0, 0.0, 0.0)
    with TwinRecorder(out_dir, run, overwrite=overwrite) as rec:
        try:
            for step in run.steps():
                pacer.wait(step.truth["exposure_t_ns"])
                rec.add(step)
                if progress is not None:
                    progress(rec.frames_written, rec.can_messages_written, rec.frames_dropped)
        except KeyboardInterrupt:
            result.interrupted = True
        finally:
            rec.drain()
        result.wall_s = time.monotonic() - wall0
        rec.finish(result)
    return result
