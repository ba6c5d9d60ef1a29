"""``kerchief segment``: a session's cloth masks, made exactly as ``process`` makes them.

The frames go through the same measuring stage (depth registered to colour, the same
segmenter and prompt), with the simulator off; only the masks are kept, in
``derived/masks/``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from kerchief.sinks.mask_store import MaskWriter
from kerchief.stage.options import ProcessOptions, make_segmenter, with_rig_defaults
from kerchief.stage.prepare import iter_frame_records, prepare_session


def segment_session(
    session_dir: str | os.PathLike,
    options: ProcessOptions,
    *,
    chunk_frames: int = 100,
    on_frame: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Segment every frame of a session into ``derived/masks/``; returns a summary.
    ``on_frame(done, total)`` reports progress."""
    options = replace(with_rig_defaults(options, session_dir), simulate=False)
    prepared = prepare_session(session_dir, options)
    total = len(prepared.frame_index)
    segmenter = make_segmenter(options, total, prepared.calibration.depth.depth_scale)
    folder = prepared.reader.derived_dir / "masks"
    writer = MaskWriter(folder, chunk_frames, meta={"segmenter": segmenter.describe()})
    empty = 0
    try:
        for n, record in enumerate(
            iter_frame_records(prepared, options, segmenter=segmenter), start=1
        ):
            empty += int(not record.mask.any())
            writer.add(record.frame.index, record.values["t_ns"], record.mask)
            if on_frame is not None:
                on_frame(n, total)
    except BaseException:
        writer.abort()  # the old masks stay whole
        raise
    writer.close()
    return {
        "masks_dir": str(Path(folder)),
        "frames": writer.frames,
        "empty_masks": empty,
        "chunks": len(writer.chunks),
        "segmenter": segmenter.describe(),
        "problems": dict(prepared.reader.problems.counts),
    }
