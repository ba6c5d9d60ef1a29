"""The batch's drape settling: each distinct lane hung still once, side by side, and kept.

A lane's settling is a function of its settling fields (gamma and the noise levels are not
read while hanging), its flat start and seed, so each distinct one runs once and is kept
(:data:`SETTLE_CACHE` lanes, least recently used dropped), bit for bit what the settling
gives: the fit's evaluations reuse their seeds and skip it after the first.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import fields, replace

import numpy as np

from kerchief.sim.chunks import chunk_kernel, chunking, lane_matrix, rest_table, to_chunks
from kerchief.sim.params import N_PARTICLES, SimParams
from kerchief.sim.rollout import SETTLE_MIN_DAMPING

SETTLE_CACHE = 4096  # settled lane states kept: the fit's evaluations reuse their seeds
_SETTLED: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
# fields the settling does not read: lanes that differ only in these hang the same
_NOT_SETTLING = ("gamma_per_s", "xi_per_substep", "damping_mode", "noise",
                 "damping_noise_per_sqrt_s", "contact_jitter_m", "contact_jitter_tau_s",
                 "restitution", "momentum_loss")  # fmt: skip
_DEFAULTS = {f.name: f.default for f in fields(SimParams) if f.name in _NOT_SETTLING}


class _Hashed:
    """A settling's parameters with their hash taken once (a frozen dataclass hashes every
    field on every lookup, and each lane's key is looked up several times)."""

    __slots__ = ("params", "_hash")

    def __init__(self, params: SimParams) -> None:
        self.params, self._hash = params, hash(params)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Hashed) and self.params == other.params


def _settle_key(p: SimParams) -> _Hashed:
    c = max(p.spring_damping_n_s_m, SETTLE_MIN_DAMPING)  # the settling's damping
    return _Hashed(replace(p, spring_damping_n_s_m=c, **_DEFAULTS))


def settled_states(params, seeds, x, rest, mat, plane0, e0, n_settle, grav, h):
    """States (x, v), (B, 8, 3) in the kernel's dtype, of lanes hung still for ``n_settle``
    sub-steps from their flat starts ``x`` with the contact held at ``plane0`` (rest radius
    ``e0``); ``rest`` (B, n_springs) and ``mat`` (B, 8, 2): the lanes' rest lengths and
    material points. Each distinct lane runs once, side by side with the others, and is kept."""
    dt = np.dtype(grav.dtype)
    memo: dict[int, _Hashed] = {}
    keys = []
    rows, e0s = plane0.tolist(), e0.tolist()
    for b, (p, s) in enumerate(zip(params, seeds, strict=True)):
        if id(p) not in memo:
            memo[id(p)] = _settle_key(p)
        keys.append((dt.str, memo[id(p)], tuple(rows[b]), e0s[b], int(s)))
    got = {k: _SETTLED[k] for k in keys if k in _SETTLED}
    first = {}
    for b, k in enumerate(keys):
        if k not in got:
            first.setdefault(k, b)
    if first:
        sub = list(first.values())
        w, n_chunks = chunking(len(sub), dt)
        sub += [sub[0]] * (n_chunks * w - len(sub))

        def chunked(a):  # (B, ...) -> (C, ..., W) for the lanes to settle
            return to_chunks(a[sub], w, dt)

        xc, vc = chunked(x), np.zeros((n_chunks, N_PARTICLES, 3, w), dt)
        held = chunked((plane0 @ params[0].basis)[:, None])  # (C, 1, 3, W)
        out = np.zeros((n_chunks, w, 1, N_PARTICLES, 3))
        table = rest_table(e0[sub][:, None], mat[sub], dt)  # the held contact: one row
        many = chunk_kernel(params[0], dt, table.size > 0)
        # held: the kernel reads row 0 of the contact, e and the damping factor (1: no noise)
        many(xc, vc, held, chunked(e0[:, None]), np.ones((n_chunks, 1, w), dt), True,
             chunked(lane_matrix(params, True).T), grav, chunked(rest), chunked(mat), table,
             h, np.zeros(0, np.int64), np.zeros(0, np.int64), out, out, n_settle)  # fmt: skip
        xs = np.moveaxis(xc, -1, 1).reshape(-1, N_PARTICLES, 3)
        vs = np.moveaxis(vc, -1, 1).reshape(-1, N_PARTICLES, 3)
        for i, k in enumerate(first):
            got[k] = (xs[i].copy(), vs[i].copy())
    for k in keys:  # most recently used last
        _SETTLED[k] = got[k]
        _SETTLED.move_to_end(k)
    while len(_SETTLED) > SETTLE_CACHE:
        _SETTLED.popitem(last=False)
    return np.stack([got[k][0] for k in keys]), np.stack([got[k][1] for k in keys])


def clear_settled() -> None:
    """Forget every settled lane state (a bench timing the settling itself)."""
    _SETTLED.clear()
