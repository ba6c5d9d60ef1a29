"""The timeline's rows from a batch of decoded CAN frames, with the rules a frame-by-frame
feed applies, as array operations (:meth:`kerchief.stage.timeline.SessionTimeline.push_batch`).

A frame-by-frame feed keeps the latest value of every bus signal, appends a reference
sample at each ``Wrist_Reference`` frame, a row at each joint-encoder frame (and, before
any, one per pair of fresh motor estimates), and drops a sample whose time does not
exceed its series' newest. Over a batch the same is: the latest values a forward fill,
"does not exceed the newest" a comparison with the running maximum.
"""

from __future__ import annotations

import numpy as np

from kerchief.control.bulk_decode import CanColumns


def carried(cols: CanColumns, role: str) -> np.ndarray:
    """Which frames of the batch carry ``role``."""
    got = cols.carried.get(role)
    return got if got is not None else np.zeros(len(cols), dtype=bool)


def forward_filled(
    cols: CanColumns, current: dict[str, float], names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Each of ``names`` as it stood after each frame of the batch (the frame's own value
    where it carries it, else the latest before, else ``current``); ``current`` is left
    holding the values after the batch."""
    n = len(cols)
    out = {}
    at = np.arange(n)
    for name in names:
        has = carried(cols, name)
        if not has.any():
            out[name] = np.full(n, current[name], dtype=float)
            continue
        last = np.maximum.accumulate(np.where(has, at, -1))
        values = np.where(last >= 0, cols.values[name][np.maximum(last, 0)], current[name])
        out[name] = values
        current[name] = float(values[-1])
    return out


def increasing(t_ns: np.ndarray, newest_ns: int | None) -> np.ndarray:
    """Which samples a series keeps: those later than every sample before them (a dropped
    one is never later than the newest kept, so the newest kept is the running maximum)."""
    if t_ns.size == 0:
        return np.zeros(0, dtype=bool)
    before = np.maximum.accumulate(t_ns)
    prev = np.empty_like(before)
    prev[0] = np.iinfo(np.int64).min if newest_ns is None else newest_ns
    prev[1:] = before[:-1]
    if newest_ns is not None:
        prev = np.maximum(prev, newest_ns)
    return t_ns > prev


def motor_pair_rows(cols: CanColumns, fresh: set[str], encoder: np.ndarray) -> np.ndarray:
    """Frames at which a motor-estimate row is due: once both motors have reported anew
    since the last one (``fresh`` carries who has, from batch to batch), on frames that are
    not joint-encoder frames."""
    m1, m2 = carried(cols, "motor_pos_1"), carried(cols, "motor_pos_2")
    rows = []
    for i in np.flatnonzero((m1 | m2) & ~encoder).tolist():
        if m1[i]:
            fresh.add("motor_pos_1")
        if m2[i]:
            fresh.add("motor_pos_2")
        if len(fresh) == 2:
            fresh.clear()
            rows.append(i)
    return np.array(rows, dtype=np.int64)


def first_true(mask: np.ndarray) -> int | None:
    """Index of the first True, or None."""
    hit = np.flatnonzero(mask)
    return int(hit[0]) if hit.size else None
