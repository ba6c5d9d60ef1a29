"""Many CAN frames decoded at once: per bus id, NumPy over the payload bytes with the DBC's
signal layout as cantools reads it (start bit, width, sign, IEEE float, scale and offset).

:meth:`kerchief.control.protocol.WristProtocol.decode` decodes one frame through cantools;
:func:`decode_columns` gives the same numbers for a whole batch (a recorded log, or the
frames that arrived since the last push) as columns: one row per kept frame, and per role
the rows that carry it with their values (a frame carries a few of the roles: a dense
column per role would hold mostly NaN, ~10x the memory of a long log). It skips and
counts what ``decode`` skips and counts (remote and error frames, unknown ids, wrong
lengths, damaged timestamps). A message
with a big-endian signal or more than 8 bytes is decoded frame by frame through cantools.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import can
import numpy as np

from kerchief.control.protocol import DecodeStats, WristProtocol

# |timestamp| beyond this (year ~2286) does not fit int64 ns: such a frame is damaged
MAX_TIMESTAMP_S = 9.2e9


@dataclass
class CanColumns:
    """Decoded frames in arrival order: host ns and bus id a row, and per role the rows that
    carry it (increasing) and its values there."""

    t_ns: np.ndarray  # int64
    frame_id: np.ndarray  # int64
    rows: dict[str, np.ndarray] = field(default_factory=dict)  # role -> int64 rows carrying it
    values: dict[str, np.ndarray] = field(default_factory=dict)  # role -> float64 at ``rows``
    bad_timestamps: int = 0  # decoded frames dropped for a non-finite or out-of-range time
    # where each frame, and each frame dropped for its time, stood among the messages decoded
    # (so a decoded log can be replayed a few messages at a time: :meth:`window`)
    at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    bad_at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    messages: int = 0  # how many messages were decoded

    def __len__(self) -> int:
        return len(self.t_ns)

    def carries(self, role: str) -> np.ndarray:
        """Which rows carry ``role`` (bool, one a row)."""
        out = np.zeros(len(self), dtype=bool)
        rows = self.rows.get(role)
        if rows is not None:
            out[rows] = True
        return out

    def values_at(self, role: str, rows: np.ndarray) -> np.ndarray:
        """``role``'s values at ``rows`` (increasing row numbers, each carrying it)."""
        return self.values[role][np.searchsorted(self.rows[role], rows)]

    def take(self, order: np.ndarray) -> CanColumns:
        """The frames in ``order`` (e.g. a time order, a permutation), the same columns."""
        rows, values = {}, {}
        for role, have in self.rows.items():
            new = np.flatnonzero(self.carries(role)[order])
            rows[role] = new
            values[role] = self.values[role][np.searchsorted(have, order[new])]
        return CanColumns(self.t_ns[order], self.frame_id[order], rows, values,
                          self.bad_timestamps, self.at[order], self.bad_at,
                          self.messages)  # fmt: skip

    def window(self, lo: int, hi: int) -> CanColumns:
        """What decoding only messages ``lo:hi`` gives (the frames in file order): the same
        frames, numbers and damaged-timestamp count, without decoding them again."""
        a, b = (int(i) for i in np.searchsorted(self.at, [lo, hi]))
        bad = np.searchsorted(self.bad_at, [lo, hi])
        rows, values = {}, {}
        for role, have in self.rows.items():
            i, j = np.searchsorted(have, [a, b])
            rows[role], values[role] = have[i:j] - a, self.values[role][i:j]
        return CanColumns(self.t_ns[a:b], self.frame_id[a:b], rows, values,
                          int(bad[1] - bad[0]), self.at[a:b] - lo,
                          self.bad_at[bad[0] : bad[1]] - lo,
                          max(0, min(hi, self.messages) - lo))  # fmt: skip


@dataclass
class RawFrames:
    """CAN frames as arrays, the fields decoding reads: time (s), bus id, DLC, data length,
    whether it is a remote or error frame, and the data: the first 8 bytes zero-padded as
    one little-endian word a frame, the whole of a longer (CAN FD) frame's beside."""

    t_s: np.ndarray  # float64
    ids: np.ndarray  # int64
    dlc: np.ndarray  # int64
    n: np.ndarray  # int64, len(data)
    bad: np.ndarray  # bool: remote or error frame
    word: np.ndarray  # uint64: data[:8] zero-padded, little-endian
    long: dict[int, bytes] = field(default_factory=dict)  # frame -> data, over 8 bytes

    def __len__(self) -> int:
        return len(self.t_s)

    def data(self, i: int) -> bytes:
        """Frame ``i``'s data bytes."""
        got = self.long.get(i)
        return got if got is not None else self.word[i : i + 1].tobytes()[: int(self.n[i])]

    @classmethod
    def of(cls, messages: Iterable[can.Message]) -> RawFrames:
        """python-can's messages as arrays (one pass)."""
        ts, ids, dlc, n, bad, data = [], [], [], [], [], []
        for m in messages:
            ts.append(m.timestamp)
            ids.append(m.arbitration_id)
            dlc.append(m.dlc)
            n.append(len(m.data))
            bad.append(m.is_error_frame or m.is_remote_frame)
            data.append(bytes(m.data))
        long = {i: d for i, d in enumerate(data) if len(d) > 8}
        word = b"".join(d[:8].ljust(8, b"\0") for d in data)
        return cls(np.array(ts, dtype=float), np.array(ids, dtype=np.int64),
                   np.array(dlc, dtype=np.int64), np.array(n, dtype=np.int64),
                   np.array(bad, dtype=bool), np.frombuffer(word, "<u8").copy(),
                   long)  # fmt: skip

    @classmethod
    def joined(cls, parts: list[RawFrames]) -> RawFrames:
        if not parts:
            return cls.of(())
        long, at = {}, 0
        for p in parts:
            long.update({at + i: d for i, d in p.long.items()})
            at += len(p)
        return cls(*(np.concatenate([getattr(p, f) for p in parts])
                     for f in ("t_s", "ids", "dlc", "n", "bad", "word")), long)  # fmt: skip


def _signal_values(word: np.ndarray, sig) -> np.ndarray:
    """One little-endian signal of every frame, scaled as cantools scales it."""
    width = int(sig.length)
    raw = (word >> np.uint64(sig.start)) & np.uint64((1 << width) - 1 if width < 64 else ~0)
    if sig.is_float:  # IEEE single or double, as struct unpacks it
        raw = raw.astype(np.uint32).view("<f4") if width == 32 else raw.view("<f8")
        value = raw.astype(float)
    elif sig.is_signed:
        signed = raw.astype(np.int64)
        if width < 64:
            signed = np.where(signed >= 1 << (width - 1), signed - (1 << width), signed)
        value = signed
    else:
        value = raw
    scale, offset = sig.conversion.scale, sig.conversion.offset
    if scale == 1 and offset == 0:  # cantools' identity: the raw value itself
        return value.astype(float)
    if isinstance(scale, int) and isinstance(offset, int) and not sig.is_float:
        return (value.astype(np.int64) * scale + offset).astype(float)  # exact integers
    return value.astype(float) * scale + offset  # Python's int * float: float(raw) * scale


def decode_columns(
    protocol: WristProtocol,
    messages: Iterable[can.Message] | RawFrames,
    stats: DecodeStats | None = None,
) -> CanColumns:
    """Every frame of ``messages`` (python-can's, or :class:`RawFrames`) that ``protocol.decode`` would decode, as columns, the
    same numbers; the skipped ones counted in ``stats`` as ``decode`` counts them."""
    stats = stats if stats is not None else DecodeStats()
    raw = messages if isinstance(messages, RawFrames) else RawFrames.of(messages)
    ts, ids, dlc, n, bad = raw.t_s, raw.ids, raw.dlc, raw.n, raw.bad
    stats.frames += len(ts)
    stats.remote_or_error += int(bad.sum())
    keep = np.zeros(len(ts), dtype=bool)
    by_row: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for fid in np.unique(ids[~bad]).tolist():
        rows = np.flatnonzero((ids == fid) & ~bad)
        spec = protocol._by_id.get(fid)
        if spec is None:
            stats.unknown_ids[fid] = stats.unknown_ids.get(fid, 0) + len(rows)
            continue
        length = spec.message.length
        short = (n[rows] != length) & (dlc[rows] == n[rows]) & (spec.min_length <= n[rows])
        short &= n[rows] < length
        ok = ((n[rows] == length) & (dlc[rows] == n[rows])) | short
        if not ok.all():
            stats.wrong_length[fid] = stats.wrong_length.get(fid, 0) + int((~ok).sum())
        rows = rows[ok]
        if rows.size == 0:
            continue
        stats.decoded += len(rows)
        keep[rows] = True
        by_row.append((rows, _spec_values(spec, raw, rows)))
    kept = np.flatnonzero(keep)
    t_s = ts[kept]
    good = np.isfinite(t_s) & (np.abs(t_s) <= MAX_TIMESTAMP_S)
    # ns rounded half to even, as Python's round() of the same product
    t_ns = np.rint(t_s[good] * 1e9).astype(np.int64)
    where = np.full(len(ts), -1, dtype=np.int64)
    where[kept[good]] = np.arange(int(good.sum()))
    out = CanColumns(t_ns, ids[kept[good]], bad_timestamps=int((~good).sum()),
                     at=kept[good].astype(np.int64), bad_at=kept[~good].astype(np.int64),
                     messages=len(ts))  # fmt: skip
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for rows, values in by_row:
        dest = where[rows]
        take = dest >= 0
        for role, v in values.items():
            parts.setdefault(role, []).append((dest[take], v[take]))
    for role, got in parts.items():  # a role may come in frames of several ids
        dest = np.concatenate([d for d, _ in got])
        order = np.argsort(dest, kind="stable")
        out.rows[role] = dest[order]
        out.values[role] = np.concatenate([v for _, v in got]).astype(float)[order]
    return out


def _spec_values(spec, raw: RawFrames, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Role values of the frames ``rows`` of one bus id."""
    signals = {s.name: s for s in spec.message.signals}
    fast = spec.message.length <= 8 and all(
        signals[name].byte_order == "little_endian" for _, name, _ in spec.roles
    )
    if fast:  # the frames' lengths are checked: at most 8 bytes, zero-padded as cantools pads
        word = raw.word[rows]
        return {role: _signal_values(word, signals[name]) * scale
                for role, name, scale in spec.roles}  # fmt: skip
    length = spec.message.length
    decoded = [spec.message.decode(raw.data(i).ljust(length, b"\0"), decode_choices=False,
                                   scaling=True) for i in rows.tolist()]  # fmt: skip
    return {role: np.array([float(d[name]) for d in decoded], dtype=float) * scale
            for role, name, scale in spec.roles}  # fmt: skip
