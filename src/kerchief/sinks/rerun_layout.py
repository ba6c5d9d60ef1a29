"""Where everything goes in a kerchief Rerun recording, and the default dashboard layout.

The entity tree mirrors the setup (docs/dashboard.md has the full table):

``world``
    The simulator's frame: rotation plane = xy, spin axis = +z, origin at the fingertip's
    rest position (beta = 0). The wrist base sits at ``(0, 0, -(D + L))``.
``world/camera`` (static pose + pinhole) with ``image/{rgb,depth,mask}`` below it.
``world/wrist`` (static base placement), ``world/wrist/end`` (per-frame pose from the
    joint encoders), ``world/wrist/fingertip_path/{measured,commanded}`` (one point per frame;
    the 3D view shows a trailing time window of them, which draws the path).
``world/cloth/sim`` (simulated particles), ``world/cloth/sim/{springs,tethers,contact}``.
``metrics/...`` scalar series.

Timelines: ``frame`` (the session's frame index) and ``capture_time`` (host-clock ``t_ns``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

APPLICATION_ID = "kerchief"
TIMELINE_FRAME = "frame"
TIMELINE_CAPTURE = "capture_time"

CAMERA = "world/camera"
IMAGE = "world/camera/image"
RGB = "world/camera/image/rgb"
DEPTH = "world/camera/image/depth"
MASK = "world/camera/image/mask"
WRIST = "world/wrist"
WRIST_END = "world/wrist/end"
TIP_MEASURED = "world/wrist/fingertip_path/measured"
TIP_COMMANDED = "world/wrist/fingertip_path/commanded"
CLOTH_SIM = "world/cloth/sim"
CLOTH_SPRINGS = "world/cloth/sim/springs"
CLOTH_TETHERS = "world/cloth/sim/tethers"
CLOTH_CONTACT = "world/cloth/sim/contact"
UNFOLDING_MEASURED = "metrics/unfolding/measured"
UNFOLDING_SIMULATED = "metrics/unfolding/simulated"
TRACKING_ERROR = "metrics/tracking_error_mm"
STEADY_CV = "metrics/steady_cv"
DROPPED_CAMERA = "metrics/dropped_frames/camera"  # gaps in the session's frame index
DROPPED_LIVE = "metrics/dropped_frames/live"  # frames the live runner dropped to keep up
LATENCY = "metrics/latency_ms"  # frame arrival -> logged, live and replay only

# metric entity -> column of the metrics table it is taken from (None: computed by the sink)
SCALAR_SOURCES: dict[str, str | None] = {
    UNFOLDING_MEASURED: "unfolding",
    UNFOLDING_SIMULATED: "sim_unfolding",
    TRACKING_ERROR: "tracking_error_mm",
    STEADY_CV: None,
    DROPPED_CAMERA: None,
    DROPPED_LIVE: None,
    LATENCY: None,
}

# The twin's camera: on the spin axis, 0.8 m from the fingertip plane, axes = world axes.
DEFAULT_CAMERA_DISTANCE_M = 0.8
MASK_CLASSES = ((0, "background", (0, 0, 0, 0)), (1, "cloth", (255, 96, 0, 140)))


def camera_pose(manifest: Any) -> tuple[np.ndarray, np.ndarray]:
    """World-from-camera (rotation 3x3, translation m) of a session's colour camera.

    The manifest describes the camera's optics but not where it stands. A session may give
    ``extra.camera_pose = {"rotation": 3x3, "translation_m": [x, y, z]}``; a twin session
    gives its camera distance; otherwise the twin's arrangement is assumed.
    """
    extra = dict(getattr(manifest, "extra", {}) or {})
    pose = extra.get("camera_pose")
    if isinstance(pose, dict):
        rot = np.asarray(pose.get("rotation", np.eye(3)), dtype=float).reshape(3, 3)
        trans = np.asarray(pose.get("translation_m", (0.0, 0.0, 0.0)), dtype=float).reshape(3)
        return rot, trans
    distance = DEFAULT_CAMERA_DISTANCE_M
    twin_camera = (extra.get("twin") or {}).get("camera") or {}
    if "distance_m" in twin_camera:
        distance = float(twin_camera["distance_m"])
    return np.eye(3), np.array([0.0, 0.0, -distance])


def wrist_base_offset_m(geometry: Any) -> np.ndarray:
    """Where the wrist base sits in the world frame: D + L below the fingertip's rest point."""
    return np.array([0.0, 0.0, -(geometry.d_m + geometry.fingertip_offset_m)])


def log_static_setup(rec: Any, manifest: Any) -> None:
    """Calibration and styling, logged once as static data."""
    import rerun as rr

    cam = manifest.camera
    k = cam.color
    rot, trans = camera_pose(manifest)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(CAMERA, rr.Transform3D(translation=trans, mat3x3=rot), static=True)
    rec.log(
        CAMERA,
        rr.Pinhole(
            image_from_camera=[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]],
            resolution=[k.width, k.height],
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.1,
        ),
        static=True,
    )
    rec.log(MASK, rr.AnnotationContext(list(MASK_CLASSES)), static=True)
    geometry = manifest.wrist.to_geometry()
    rec.log(WRIST, rr.Transform3D(translation=wrist_base_offset_m(geometry)), static=True)
    rec.log(WRIST, rr.TransformAxes3D(0.05), static=True)
    rec.log(WRIST_END, rr.TransformAxes3D(0.03), static=True)
    tip = [0.0, 0.0, geometry.fingertip_offset_m]
    rec.log(f"{WRIST_END}/finger", rr.LineStrips3D([[[0.0, 0.0, 0.0], tip]]), static=True)
    rec.log(
        TIP_MEASURED, rr.Points3D.from_fields(colors=[(40, 200, 80)], radii=[0.002]), static=True
    )
    rec.log(
        TIP_COMMANDED, rr.Points3D.from_fields(colors=[(230, 60, 60)], radii=[0.002]), static=True
    )
    rec.log(CLOTH_SIM, rr.Points3D.from_fields(colors=[(80, 140, 255)], radii=[0.008]), static=True)
    rec.log(
        CLOTH_CONTACT, rr.Points3D.from_fields(colors=[(255, 200, 0)], radii=[0.01]), static=True
    )
    rec.log(CLOTH_SPRINGS, rr.LineStrips3D.from_fields(colors=[(80, 140, 255)]), static=True)
    rec.log(CLOTH_TETHERS, rr.LineStrips3D.from_fields(colors=[(120, 120, 120)]), static=True)
    styles = {
        UNFOLDING_MEASURED: ("measured", (40, 200, 80)),
        UNFOLDING_SIMULATED: ("simulated", (80, 140, 255)),
        TRACKING_ERROR: ("tracking error [mm]", (230, 60, 60)),
        STEADY_CV: ("CV of unfolding (trailing window)", (200, 160, 40)),
        DROPPED_CAMERA: ("dropped by camera", (150, 150, 150)),
        DROPPED_LIVE: ("dropped to keep up", (255, 120, 0)),
        LATENCY: ("frame-to-log latency [ms]", (180, 90, 220)),
    }
    for path, (name, color) in styles.items():
        rec.log(path, rr.SeriesLines(names=[name], colors=[color]), static=True)


def default_blueprint(trail_s: float = 1.0) -> Any:
    """Images on the left, the 3D scene in the middle, time series on the right."""
    import rerun.blueprint as rrb

    trailing = rrb.VisibleTimeRange(
        TIMELINE_CAPTURE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-trail_s),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    images = rrb.Vertical(
        rrb.Spatial2DView(name="camera + mask", origin=IMAGE, contents=[RGB, MASK]),
        rrb.Spatial2DView(name="depth", origin=IMAGE, contents=[DEPTH]),
        name="images",
    )
    scene = rrb.Spatial3DView(
        name="setup (3D)",
        origin="world",
        contents=["+ world/**", f"- {DEPTH}"],  # the depth point cloud is slow to draw
        time_ranges=[trailing],
    )
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="unfolding", origin="metrics/unfolding"),
        rrb.TimeSeriesView(name="tracking error", contents=[TRACKING_ERROR]),
        rrb.TimeSeriesView(name="steady CV", contents=[STEADY_CV]),
        rrb.TimeSeriesView(name="pipeline", contents=["metrics/dropped_frames/**", LATENCY]),
        name="metrics",
    )
    return rrb.Blueprint(
        rrb.Horizontal(images, scene, series, column_shares=[1.0, 1.2, 1.2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE_FRAME),
    )
