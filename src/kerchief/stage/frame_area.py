"""One session frame measured exactly as ``process`` measures it: a user's mask
(``kerchief area --session DIR --frame N --mask M.png``) or the segmenter's mask of a cloth
laid flat (``kerchief rig measure-cloth``), on depth registered to the colour camera."""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

import numpy as np

from kerchief.capture.session_reader import SessionReader
from kerchief.errors import ConfigError, DataError
from kerchief.metrics.area import pinhole_area
from kerchief.segmentation.soft_edge import edge_coverage
from kerchief.stage.measure import Calibration
from kerchief.stage.options import ProcessOptions, make_segmenter
from kerchief.types import Frame


def _frame(reader: SessionReader, index: int) -> Frame:
    if index < 0:
        raise ConfigError(f"--frame must be >= 0, got {index}")
    for frame in reader.frames(start=index, stop=index + 1):
        return frame
    problems = "; ".join(reader.problems.summary()[:2])
    raise DataError(
        f"{reader.root}: no readable frame {index}" + (f" ({problems})" if problems else "")
        + " — `kerchief info` lists the session's frames"
    )  # fmt: skip


def _area(frame: Frame, mask: np.ndarray, calibration: Calibration, registered: bool) -> dict:
    k = calibration.measuring
    if mask.shape != frame.color.shape[:2]:
        raise ConfigError(
            f"mask is {mask.shape[1]}x{mask.shape[0]} but the colour image is "
            f"{frame.color.shape[1]}x{frame.color.shape[0]}; draw it on the colour frame"
        )
    r = pinhole_area(mask, frame.depth, k.fx, k.fy, k.depth_scale, cx=k.cx, cy=k.cy,
                     coverage=edge_coverage(frame.color, mask))  # fmt: skip
    out: dict[str, Any] = r.as_dict()
    out.update(frame=int(frame.index), registered=registered, fx=k.fx, fy=k.fy)
    return out


def measure_session_frame(
    session_dir: str | os.PathLike,
    index: int,
    mask: np.ndarray,
    options: ProcessOptions | None = None,
) -> dict[str, Any]:
    """The area of ``mask`` (bool, colour-image pixels) on frame ``index`` of a session."""
    options = options or ProcessOptions()
    reader = SessionReader(session_dir)
    calibration = Calibration.from_manifest(reader.manifest)
    frame = _frame(reader, index)
    registered = options.register_depth and calibration.needs_registration
    frame = calibration.registered(frame, options.register_depth)
    out = _area(frame, np.asarray(mask, bool), calibration, registered)
    out["session"] = str(session_dir)
    return out


def measure_cloth(
    session_dir: str | os.PathLike, index: int, options: ProcessOptions | None = None
) -> dict[str, Any]:
    """Segment frame ``index`` (the cloth laid flat, facing the camera) and measure it: the
    per-pixel area is the value for the rig file's ``handkerchief.unfolded_area_m2``."""
    options = replace(options or ProcessOptions(), simulate=False)
    reader = SessionReader(session_dir)
    calibration = Calibration.from_manifest(reader.manifest)
    frame = calibration.registered(_frame(reader, index), options.register_depth)
    segmenter = make_segmenter(options, 1, calibration.depth.depth_scale)
    mask = next(iter(segmenter.segment(iter([frame]), options.prompt())))
    out = _area(frame, mask, calibration, options.register_depth and calibration.needs_registration)
    out["session"] = str(session_dir)
    out["unfolded_area_m2"] = out["area_m2_per_pixel"]
    if not mask.any():
        raise DataError(
            f"frame {index}: the segmenter found no cloth; give --prompt-box or --prompt-point"
        )
    return out
