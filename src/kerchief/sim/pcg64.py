"""NumPy's standard normals, drawn inline: PCG64 and the ziggurat of ``Generator.standard_normal``.

Numba's own ``Generator.standard_normal`` calls NumPy's PCG64 through a function pointer
for every 64-bit word (~7 ns a normal here); written inline, the 128-bit step is a few
multiplies (~4 ns). The numbers are NumPy's, bit for bit: the same state step (state =
state * M + inc, then the XSL-RR output of the new state), the same ziggurat with NumPy's
tables (as Numba ships them), the same tail and wedge draws (tests/sim/test_sim_pcg64.py
draws against ``Generator.standard_normal`` over many seeds, both rejection branches
included). A state is a uint64 row (state high, state low, increment high, increment low).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.random._constants import (  # NumPy's ziggurat tables, as Numba uses them
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

from kerchief.errors import ConfigError

PCG64_MULT = 0x2360ED051FC65DA44385DF649FCCF645  # PCG's default 128-bit multiplier
_U64 = (1 << 64) - 1
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53: NumPy's next_double from 53 bits


@intrinsic
def _step(typingctx, hi, lo, inc_hi, inc_lo):
    """(high, low) of state * M + inc in 128 bits and the XSL-RR output of that state."""
    sig = types.UniTuple(types.uint64, 3)(types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i128, i64 = ir.IntType(128), ir.IntType(64)

        def join(h, lo_):
            up = builder.shl(builder.zext(h, i128), ir.Constant(i128, 64))
            return builder.or_(up, builder.zext(lo_, i128))

        st = builder.add(builder.mul(join(args[0], args[1]), ir.Constant(i128, PCG64_MULT)),
                         join(args[2], args[3]))  # fmt: skip
        new_hi = builder.trunc(builder.lshr(st, ir.Constant(i128, 64)), i64)
        new_lo = builder.trunc(st, i64)
        x = builder.xor(new_hi, new_lo)
        rot = builder.lshr(new_hi, ir.Constant(i64, 58))
        back = builder.and_(builder.sub(ir.Constant(i64, 0), rot), ir.Constant(i64, 63))
        out = builder.or_(builder.lshr(x, rot), builder.shl(x, back))
        return context.make_tuple(builder, signature.return_type, [new_hi, new_lo, out])

    return sig, codegen


@nb.njit(inline="always", error_model="numpy")
def _draw(hi, lo, ihi, ilo):
    """One ziggurat try: (hi, lo, x, idx, rabs); x is the normal when rabs < ki[idx]."""
    hi, lo, r = _step(hi, lo, ihi, ilo)
    idx = r & np.uint64(0xFF)
    r >>= np.uint64(8)
    rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
    x = rabs * wi_double[idx]
    if r & np.uint64(1):
        x = -x
    return hi, lo, x, idx, rabs


@nb.njit(cache=True, error_model="numpy")
def _rejected(hi, lo, ihi, ilo, idx, rabs, x):
    """(hi, lo, normal) after a try that missed its box (~1 %): the tail beyond r or the
    wedge test, then new tries until one is accepted, as NumPy's ziggurat does."""
    while True:
        if idx == 0:  # the tail beyond r
            while True:
                hi, lo, u1 = _step(hi, lo, ihi, ilo)
                hi, lo, u2 = _step(hi, lo, ihi, ilo)
                xx = -ziggurat_nor_inv_r * np.log1p(-((u1 >> np.uint64(11)) * _TO_UNIT))
                yy = -np.log1p(-((u2 >> np.uint64(11)) * _TO_UNIT))
                if yy + yy > xx * xx:
                    tail = ziggurat_nor_r + xx
                    return hi, lo, (-tail if (rabs >> np.uint64(8)) & np.uint64(1) else tail)
        hi, lo, u = _step(hi, lo, ihi, ilo)  # the wedge
        f0, f1 = fi_double[idx - 1], fi_double[idx]
        if (f0 - f1) * ((u >> np.uint64(11)) * _TO_UNIT) + f1 < np.exp(-0.5 * x * x):
            return hi, lo, x
        hi, lo, x, idx, rabs = _draw(hi, lo, ihi, ilo)
        if rabs < ki_double[idx]:
            return hi, lo, x


@nb.njit(cache=True, error_model="numpy")
def fill_normals(st, w, out):
    """Fill ``out`` with standard normals from state row ``w`` of ``st`` (W, 4), advanced in
    place: what ``Generator.standard_normal(out.size)`` gives for that PCG64 state. The
    state stays in registers for the whole fill."""
    hi, lo, ihi, ilo = st[w, 0], st[w, 1], st[w, 2], st[w, 3]
    for i in range(out.shape[0]):
        hi, lo, x, idx, rabs = _draw(hi, lo, ihi, ilo)
        if not rabs < ki_double[idx]:
            hi, lo, x = _rejected(hi, lo, ihi, ilo, idx, rabs, x)
        out[i] = x
    st[w, 0], st[w, 1] = hi, lo


@nb.njit(cache=True, error_model="numpy")
def fill_normals_lanes(st, out):
    """Column w of ``out`` (m, W) filled from state row w of ``st`` (W, 4), as
    :func:`fill_normals` fills it, two lanes interleaved: their 128-bit steps are independent
    chains, so each hides the other's multiply latency (~30 % less time a normal here)."""
    m, w_n = out.shape
    for w in range(0, w_n - 1, 2):
        ha, la, ia, ja = st[w, 0], st[w, 1], st[w, 2], st[w, 3]
        hb, lb, ib, jb = st[w + 1, 0], st[w + 1, 1], st[w + 1, 2], st[w + 1, 3]
        for i in range(m):
            ha, la, xa, ka, ra = _draw(ha, la, ia, ja)
            hb, lb, xb, kb, rb = _draw(hb, lb, ib, jb)
            if not ra < ki_double[ka]:
                ha, la, xa = _rejected(ha, la, ia, ja, ka, ra, xa)
            if not rb < ki_double[kb]:
                hb, lb, xb = _rejected(hb, lb, ib, jb, kb, rb, xb)
            out[i, w], out[i, w + 1] = xa, xb
        st[w, 0], st[w, 1], st[w + 1, 0], st[w + 1, 1] = ha, la, hb, lb
    if w_n % 2:
        fill_normals(st, w_n - 1, out[:, w_n - 1])


# NumPy's SeedSequence hash (numpy/random/bit_generator.pyx), 32-bit words, pool of 4
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R, _M32 = 0xCA01F9DD, 0x4973F715, 0xFFFFFFFF


@nb.njit(cache=True)
def _seeded_row(words, n_words, out):
    """``out`` (4,) uint64: the PCG64 state row that ``np.random.PCG64(SeedSequence(e))``
    starts from, for the entropy e whose uint32 words are ``words[:n_words]`` (n_words <= 4)."""
    m32 = np.uint64(_M32)
    hc = np.uint64(_INIT_A)
    pool = np.empty(4, np.uint64)

    def hashmix(value, hc):
        value ^= hc
        hc = (hc * np.uint64(_MULT_A)) & m32
        value = (value * hc) & m32
        return value ^ (value >> np.uint64(16)), hc

    for i in range(4):
        pool[i], hc = hashmix(words[i] if i < n_words else np.uint64(0), hc)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                hm, hc = hashmix(pool[i_src], hc)
                r = (np.uint64(_MIX_L) * pool[i_dst] - np.uint64(_MIX_R) * hm) & m32
                pool[i_dst] = r ^ (r >> np.uint64(16))
    hb = np.uint64(_INIT_B)
    val = np.zeros(4, np.uint64)  # generate_state(4, uint64): 8 words, little-endian pairs
    for i in range(8):
        d = pool[i % 4] ^ hb
        hb = (hb * np.uint64(_MULT_B)) & m32
        d = (d * hb) & m32
        val[i // 2] |= (d ^ (d >> np.uint64(16))) << np.uint64(32 * (i % 2))
    # pcg_setseq_128_srandom_r: inc = seq << 1 | 1, step from 0, add the state, step
    ihi = (val[2] << np.uint64(1)) | (val[3] >> np.uint64(63))
    ilo = (val[3] << np.uint64(1)) | np.uint64(1)
    lo = ilo + val[1]
    hi = ihi + val[0] + (np.uint64(1) if lo < ilo else np.uint64(0))
    hi, lo, _ = _step(hi, lo, ihi, ilo)
    out[0], out[1], out[2], out[3] = hi, lo, ihi, ilo


@nb.njit(cache=True)
def seeded_states(seeds, offset, tag):
    """PCG64 state rows (B, 4) of ``np.random.default_rng(seed + offset)`` for every seed
    (``tag`` < 0), or of ``default_rng([seed + offset, tag])``: seeds + offset in [0, 2^64)."""
    out = np.empty((seeds.shape[0], 4), np.uint64)
    words = np.empty(4, np.uint64)
    for b in range(seeds.shape[0]):
        s = np.uint64(seeds[b]) + np.uint64(offset)
        words[0], n = s & np.uint64(_M32), 1
        if s >> np.uint64(32):
            words[1], n = s >> np.uint64(32), 2
        if tag >= 0:
            words[n], n = np.uint64(tag), n + 1
        _seeded_row(words, n, out[b])
    return out


def seed_states(seeds: np.ndarray, offset: int = 0, tag: int | None = None) -> np.ndarray:
    """The PCG64 state rows (B, 4) of ``default_rng(seed + offset)`` (``tag``: of
    ``default_rng([seed + offset, tag])``) for int seeds, without a generator per seed."""
    seeds = np.asarray(seeds, np.int64)
    if seeds.size and (seeds.min() + offset < 0 or (tag is not None and tag < 0)):
        raise ConfigError(f"seeds must be non-negative integers, got {seeds.min() + offset}")
    return seeded_states(seeds, offset, -1 if tag is None else tag)


@nb.njit(cache=True)
def normals_rows(st, n):
    """(B, n) standard normals, row b drawn from state row b of ``st`` (advanced in place)."""
    out = np.empty((st.shape[0], n))
    for b in range(st.shape[0]):
        fill_normals(st, b, out[b])
    return out


def pcg64_state(rng: np.random.Generator) -> np.ndarray:
    """The uint64 row (state high, low, increment high, low) of a PCG64 generator."""
    if not isinstance(rng.bit_generator, np.random.PCG64):
        raise ConfigError(f"inline normals need a PCG64 generator, got {type(rng.bit_generator)}")
    s = rng.bit_generator.state["state"]
    return np.array([s["state"] >> 64, s["state"] & _U64, s["inc"] >> 64, s["inc"] & _U64],
                    np.uint64)  # fmt: skip
