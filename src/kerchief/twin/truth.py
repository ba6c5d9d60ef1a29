"""``truth/`` of a twin session: what really happened, for tests and evaluations.

- ``truth/frames.csv``: one row per camera frame, dropped ones included (``delivered`` 0),
  flushed per frame; columns :data:`TRUTH_COLUMNS`.
- ``truth/clock.json``: the true camera clock mapping and CAN capture faults.
- ``truth/masks/NNNNNN.png``: noise-free cloth silhouette (255 = cloth), if enabled.
- ``truth/cloth.npz``: ``positions_m`` (n_frames, 8, 3) particle positions (world, m).
- ``truth/summary.json``: counts of the run (written last).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from kerchief.fileio.atomic import atomic_path, atomic_write_json

TRUTH_COLUMNS = (
    "index",
    "delivered",
    "exposure_t_ns",
    "device_t_ns",
    "host_t_ns",
    "area_m2",
    "unfolding",
    "overlap_m2",
    "folded",
    "silhouette_px",
    "silhouette_area_m2",
    "median_depth_m",
    "alpha_rad",
    "beta_rad",
    "fingertip_x_m",
    "fingertip_y_m",
    "fingertip_w_m",
)


class TruthWriter:
    def __init__(self, session_dir: Path, write_masks: bool = True) -> None:
        self.dir = Path(session_dir) / "truth"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.write_masks = write_masks
        if write_masks:
            (self.dir / "masks").mkdir(exist_ok=True)
        self._csv = open(self.dir / "frames.csv", "w", encoding="utf-8")  # noqa: SIM115
        self._csv.write(",".join(TRUTH_COLUMNS) + "\n")
        self._positions: list[np.ndarray] = []

    def write_clock(self, clock: dict) -> None:
        atomic_write_json(self.dir / "clock.json", clock)

    def write_frame(self, row: dict, mask: np.ndarray, positions_m: np.ndarray) -> None:
        if self.write_masks:
            (self.dir / "masks" / f"{row['index']:06d}.png").write_bytes(mask_png(mask))
        self._csv.write(",".join(_fmt(row[c]) for c in TRUTH_COLUMNS) + "\n")
        self._csv.flush()
        self._positions.append(positions_m.astype(np.float32))

    def finish(self, summary: dict) -> dict:
        if self._positions:
            with atomic_path(self.dir / "cloth.npz") as tmp:
                np.savez(tmp, positions_m=np.stack(self._positions))
        summary = {k: v for k, v in summary.items() if k != "truth"}
        atomic_write_json(self.dir / "summary.json", summary)
        return summary

    def close(self) -> None:
        self._csv.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))


def read_truth(session_dir: str | Path):
    """truth/frames.csv as a pandas DataFrame (integer columns kept as int64)."""
    import pandas as pd

    return pd.read_csv(Path(session_dir) / "truth" / "frames.csv")


def mask_png(mask: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return buf.tobytes()
