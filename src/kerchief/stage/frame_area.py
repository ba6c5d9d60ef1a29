"""One session frame measured by process's own stage: a user's mask (``kerchief area
--session DIR --frame N --mask M.png``) or the segmenter's mask of a cloth laid flat
(``kerchief rig measure-cloth``), both through :func:`~kerchief.stage.measure.measure_frames`
with the session's rig defaults (segmenter, prompts), on depth registered to the colour
camera as process registers it."""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

import numpy as np

from kerchief.capture.problems import Problems
from kerchief.capture.session_reader import SessionReader
from kerchief.errors import ConfigError, DataError
from kerchief.segmentation import GivenMask, Segmenter
from kerchief.stage.measure import REGISTERED, Calibration, measure_frames
from kerchief.stage.options import ProcessOptions, make_segmenter, with_rig_defaults
from kerchief.types import Frame, FrameRecord


class _OneFrame:
    """The context of a frame measured on its own: its arrival time, no wrist, no sim."""

    origin_ns = None

    def time_ns(self, frame: Frame) -> int | None:
        return int(frame.t_ns)

    def signals(self, frame: Frame, t_ns: int) -> tuple[dict[str, float], list[str]]:
        return {}, []

    def simulated(self, frame: Frame, t_ns: int) -> None:
        return None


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


def _measure(session_dir, index: int, options: ProcessOptions, segmenter=None) -> dict[str, Any]:
    """Frame ``index`` through the measuring stage; the area columns of its row."""
    options = replace(with_rig_defaults(options, session_dir), simulate=False)
    reader = SessionReader(session_dir)
    calibration = Calibration.from_manifest(reader.manifest)
    frame = _frame(reader, index)
    if segmenter is None:
        segmenter = make_segmenter(options, 1, calibration.depth.depth_scale)
    problems = Problems()
    records: list[FrameRecord] = list(
        measure_frames(
            [frame],
            _OneFrame(),
            calibration,
            options,
            segmenter=segmenter,
            num_frames=1,
            problems=problems,
            workers=0,
        )  # fmt: skip
    )
    if not records:
        raise DataError(f"frame {index}: " + "; ".join(problems.messages[:1]))
    v, k = records[0].values, calibration.measuring
    return {
        "frame": int(index),
        "mask_px": int(v["mask_px"]),
        "median_depth_m": float(v["median_depth_m"]),
        "area_m2_median": float(v["area_m2"]),
        "area_m2_per_pixel": float(v["area_m2_per_pixel"]),
        "valid_depth_fraction": float(v["valid_depth_fraction"]),
        "flags": [f for f in str(v["flags"]).split(";") if f],
        "seg_confidence": float(v["seg_confidence"]),
        "registered": REGISTERED in records[0].frame.flags,
        "fx": k.fx,
        "fy": k.fy,
        "session": str(session_dir),
        "options": options.to_dict(),
    }


def measure_session_frame(
    session_dir: str | os.PathLike,
    index: int,
    mask: np.ndarray,
    options: ProcessOptions | None = None,
) -> dict[str, Any]:
    """The area of ``mask`` (bool, colour-image pixels) on frame ``index`` of a session."""
    segmenter: Segmenter = GivenMask(np.asarray(mask, bool))
    return _measure(session_dir, index, options or ProcessOptions(), segmenter)


def measure_cloth(
    session_dir: str | os.PathLike, index: int, options: ProcessOptions | None = None
) -> dict[str, Any]:
    """Segment frame ``index`` (the cloth laid flat, facing the camera) and measure it: the
    per-pixel area is the value for the rig file's ``handkerchief.unfolded_area_m2``."""
    out = _measure(session_dir, index, options or ProcessOptions())
    out["unfolded_area_m2"] = out["area_m2_per_pixel"]
    if out["mask_px"] == 0:
        raise DataError(
            f"frame {index}: the segmenter found no cloth; give --prompt-box or --prompt-point"
        )
    return out
