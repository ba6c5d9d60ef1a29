"""The timeline's rows from a batch of decoded CAN frames, with the rules a frame-by-frame
feed applies, as array operations (:meth:`kerchief.stage.timeline.SessionTimeline.push_batch`).

A frame-by-frame feed keeps the latest value of every bus signal, appends a reference
sample at each ``Wrist_Reference`` frame, a row at each joint-encoder frame (and, before
any, one per pair of fresh motor estimates), and drops a sample whose time does not
exceed its series' newest. Over a batch the same is: the latest values a forward fill,
"does not exceed the newest" a comparison with the running maximum. :class:`Series` holds
one of the timeline's series (encoder rows, motor rows, reference samples).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from kerchief.control.bulk_decode import CanColumns


def forward_filled(
    cols: CanColumns, current: dict[str, float], names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Each of ``names`` as it stood after each frame of the batch (the frame's own value
    where it carries it, else the latest before, else ``current``); ``current`` is left
    holding the values after the batch."""
    n = len(cols)
    out = {}
    for name in names:
        rows = cols.rows.get(name)
        if rows is None or not rows.size:
            out[name] = np.full(n, current[name], dtype=float)
            continue
        seen = np.cumsum(cols.carries(name))  # how many frames up to each carried it
        values = np.where(seen > 0, cols.values[name][np.maximum(seen - 1, 0)], current[name])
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
    m1, m2 = cols.carries("motor_pos_1"), cols.carries("motor_pos_2")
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


def first_commanded(t, enc_at, enc_keep, motor_at, motor_keep, enc_first_ns) -> int | None:
    """The first kept, commanded row whose series is the one read at its time (motor rows
    only until the first encoder row, at or before them): time zero of t90."""
    best: tuple[int, int] | None = None  # (frame position, time)
    hit = first_true(enc_keep[0] & enc_keep[1])
    if hit is not None:
        best = (int(enc_at[hit]), int(t[enc_at[hit]]))
    first_enc = first_true(enc_keep[0])
    for k in np.flatnonzero(motor_keep[0] & motor_keep[1]).tolist():
        i = int(motor_at[k])
        if best is not None and best[0] < i:
            break
        e = enc_first_ns
        if e is None and first_enc is not None and int(enc_at[first_enc]) < i:
            e = int(t[enc_at[first_enc]])
        if e is None or e > int(t[i]):
            best = (i, int(t[i]))
            break
    return None if best is None else best[1]


@dataclass
class Series:
    """Strictly increasing sample times and one value row per sample (bounded history), the
    rows in one float64 array that doubles as it fills (a Python tuple a sample took ~5x the
    memory over a 30 s history)."""

    t_ns: list[int] = field(default_factory=list)
    first_ns: int | None = None
    dropped: int = 0  # samples whose time did not increase
    _rows: np.ndarray | None = field(default=None, repr=False)

    @property
    def values(self) -> np.ndarray:
        """(samples, signals) float64, one row a sample of ``t_ns``."""
        if self._rows is None:
            return np.zeros((0, 0))
        return self._rows[: len(self.t_ns)]

    def extend(self, t_ns: np.ndarray, values: np.ndarray, keep: np.ndarray) -> int:
        """Append the samples ``keep`` marks (``keep``: :func:`increasing`), count
        the others dropped; returns how many were kept."""
        kept = int(keep.sum())
        self.dropped += len(keep) - kept
        if kept:
            n = len(self.t_ns)
            rows = np.asarray(values, dtype=np.float64)[keep]
            if self._rows is None or self._rows.shape[0] < n + kept:
                grown = np.empty((max(1024, 2 * (n + kept)), rows.shape[1]))
                if self._rows is not None:
                    grown[:n] = self._rows[:n]
                self._rows = grown
            self._rows[n : n + kept] = rows
            self.t_ns.extend(t_ns[keep].tolist())
            self.first_ns = self.t_ns[0] if self.first_ns is None else self.first_ns
        return kept

    def trim(self, retention_ns: int | None) -> None:
        if retention_ns is None or len(self.t_ns) < 1024:
            return
        k = bisect.bisect_left(self.t_ns, self.t_ns[-1] - retention_ns)
        if k > len(self.t_ns) // 2:  # in chunks: amortised O(1) per sample
            n = len(self.t_ns)
            assert self._rows is not None
            self._rows[: n - k] = self._rows[k:n]
            del self.t_ns[:k]

    @property
    def newest_ns(self) -> int | None:
        return self.t_ns[-1] if self.t_ns else None

    def bracket(self, t_ns: int) -> tuple[int, int] | None:
        """(index before or at t, first index at or after t); None outside the series."""
        k = bisect.bisect_left(self.t_ns, t_ns)
        if k == len(self.t_ns) or (k == 0 and self.t_ns[0] != t_ns):
            return None
        if self.t_ns[k] == t_ns:
            return k, k
        return k - 1, k
