"""Small synthetic sessions with a known metrics table, for export tests and benchmarks.

Written with the real :class:`~kerchief.capture.session_writer.SessionWriter`, so they are
ordinary session folders; ``derived/metrics.parquet`` holds analytic per-frame values in
the pipeline's schema (:data:`kerchief.types.METRICS_COLUMNS`), so an export
can be compared against it value by value. Images are smooth (a shaded disc moving over
a gradient) so that video coding quality is measured on content like a camera's.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from kerchief.capture.manifest import SessionManifest, StrategyModel, default_camera
from kerchief.capture.session_writer import SessionWriter
from kerchief.fileio.atomic import atomic_path
from kerchief.types import METRICS_COLUMNS


def demo_frame(
    i: int, width: int, height: int, fps: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(RGB uint8, depth uint16 mm) of frame ``i``."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    phase = 2 * math.pi * (i / fps) * 0.5 + seed
    cx = width * (0.5 + 0.25 * math.cos(phase))
    cy = height * (0.5 + 0.25 * math.sin(phase))
    r = 0.2 * min(width, height)
    d2 = ((x - cx) ** 2 + (y - cy) ** 2) / (r * r)
    inside = d2 < 1.0
    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[..., 0] = 60 + 80 * x / width
    rgb[..., 1] = 70 + 60 * y / height
    rgb[..., 2] = 90 + 30 * (seed % 3)
    shade = np.clip(1.0 - 0.5 * d2, 0.0, 1.0)
    rgb[inside] = np.stack([220 * shade, 120 + 80 * shade, 40 + 30 * shade], -1)[inside]
    depth = np.full((height, width), 900.0, dtype=np.float32) - 0.1 * y
    depth[inside] = 600.0 + 50.0 * d2[inside]
    return np.clip(rgb, 0, 255).astype(np.uint8), np.rint(depth).astype(np.uint16)


def demo_metrics(index: np.ndarray, t_ns: np.ndarray, fps: float, seed: int) -> pd.DataFrame:
    """Analytic values for every metrics column (a few stay NaN, like missing signals)."""
    t_s = (t_ns - t_ns[0]) / 1e9
    w = 2 * math.pi * 0.5
    table: dict[str, np.ndarray] = {
        "frame_index": index.astype(np.int64),
        "t_ns": t_ns.astype(np.int64),
        "t_s": t_s,
        "device_t_ns": (t_ns - 12345).astype(np.int64),
        "mask_px": (1000 + 10 * index).astype(np.int64),
        "flags": np.array([""] * len(index), dtype=object),
    }
    for n, name in enumerate(METRICS_COLUMNS):
        if name in table:
            continue
        table[name] = np.sin(w * t_s + 0.3 * n + seed) * (1 + 0.1 * n)
    table["unfolding"] = np.clip(0.5 + 0.4 * np.sin(w * t_s + seed), 0, 1)
    table["area_m2"] = table["unfolding"] * 0.0693
    table["sim_unfolding"] = np.full(len(index), np.nan)
    return pd.DataFrame({c: table[c] for c in METRICS_COLUMNS})


def write_demo_session(
    out_dir: str | os.PathLike,
    n_frames: int = 30,
    width: int = 64,
    height: int = 48,
    fps: float = 30.0,
    seed: int = 0,
    drop: tuple[int, ...] = (),
    with_metrics: bool = True,
    strategy: str = "accel",
    color_format: str = "png",
) -> Path:
    """Write a session folder of ``n_frames`` frames (minus the ``drop``ped indices)."""
    out = Path(out_dir)
    manifest = SessionManifest(
        source="kerchief.datasets.demo_session",
        camera=default_camera(width=width, height=height, fps=fps, color_format=color_format),
        strategy=StrategyModel(name=strategy),
    )
    t0 = 1_700_000_000_000_000_000 + seed * 10**12
    period_ns = round(1e9 / fps)
    written, times = [], []
    with SessionWriter(out, manifest, with_can=False) as writer:
        for i in range(n_frames):
            if i in drop:
                continue
            color, depth = demo_frame(i, width, height, fps, seed)
            # Real capture times jitter around the nominal period.
            t = t0 + i * period_ns + (i * 7919 % 13) * 1000
            writer.write_frame(color, depth, host_t_ns=t, device_t_ns=t - 12345, index=i)
            written.append(i)
            times.append(t)
    if with_metrics:
        table = demo_metrics(np.asarray(written), np.asarray(times, dtype=np.int64), fps, seed)
        with atomic_path(out / "derived" / "metrics.parquet") as tmp:
            table.to_parquet(tmp, index=False)
    return out
