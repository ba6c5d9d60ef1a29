"""Many CAN frames decoded at once: per bus id, NumPy over the payload bytes with the DBC's
signal layout as cantools reads it (start bit, width, sign, IEEE float, scale and offset).

:meth:`kerchief.control.protocol.WristProtocol.decode` decodes one frame through cantools;
:func:`decode_columns` gives the same numbers for a whole batch (a recorded log, or the
frames that arrived since the last push) as columns: one row per kept frame, one column per
role (NaN where the frame does not carry it). It skips and counts what ``decode`` skips and
counts (remote and error frames, unknown ids, wrong lengths, damaged timestamps). A message
with a big-endian signal or more than 8 bytes is decoded frame by frame through cantools.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import can
import numpy as np

from kerchief.control.protocol import DecodeStats, WristProtocol

# |timestamp| beyond this (year ~2286) does not fit int64 ns: such a frame is damaged
MAX_TIMESTAMP_S = 9.2e9


@dataclass
class CanColumns:
    """Decoded frames in arrival order: host ns, bus id, and per role its value and whether
    the frame carries it."""

    t_ns: np.ndarray  # int64
    frame_id: np.ndarray  # int64
    values: dict[str, np.ndarray] = field(default_factory=dict)  # role -> float64, NaN absent
    carried: dict[str, np.ndarray] = field(default_factory=dict)  # role -> bool
    bad_timestamps: int = 0  # decoded frames dropped for a non-finite or out-of-range time
    # where each frame, and each frame dropped for its time, stood among the messages decoded
    # (so a decoded log can be replayed a few messages at a time: :meth:`window`)
    at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    bad_at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    messages: int = 0  # how many messages were decoded

    def __len__(self) -> int:
        return len(self.t_ns)

    def take(self, rows: np.ndarray) -> CanColumns:
        """The frames ``rows`` (e.g. a time order), the same columns."""
        return CanColumns(self.t_ns[rows], self.frame_id[rows],
                          {r: v[rows] for r, v in self.values.items()},
                          {r: c[rows] for r, c in self.carried.items()},
                          self.bad_timestamps, self.at[rows], self.bad_at,
                          self.messages)  # fmt: skip

    def window(self, lo: int, hi: int) -> CanColumns:
        """What decoding only messages ``lo:hi`` gives (the frames in file order): the same
        frames, numbers and damaged-timestamp count, without decoding them again."""
        a, b = np.searchsorted(self.at, [lo, hi])
        bad = np.searchsorted(self.bad_at, [lo, hi])
        rows = slice(int(a), int(b))
        return CanColumns(self.t_ns[rows], self.frame_id[rows],
                          {r: v[rows] for r, v in self.values.items()},
                          {r: c[rows] for r, c in self.carried.items()},
                          int(bad[1] - bad[0]), self.at[rows] - lo,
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
    for rows, values in by_row:
        dest = where[rows]
        take = dest >= 0
        for role, v in values.items():
            if role not in out.values:
                out.values[role] = np.full(len(t_ns), math.nan)
                out.carried[role] = np.zeros(len(t_ns), dtype=bool)
            out.values[role][dest[take]] = v[take]
            out.carried[role][dest[take]] = True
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
