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


@nb.njit(cache=True, error_model="numpy")
def fill_normals(st, w, out):
    """Fill ``out`` with standard normals from state row ``w`` of ``st`` (W, 4), advanced in
    place: what ``Generator.standard_normal(out.size)`` gives for that PCG64 state. The
    state stays in registers for the whole fill."""
    hi, lo, ihi, ilo = st[w, 0], st[w, 1], st[w, 2], st[w, 3]
    for i in range(out.shape[0]):
        while True:
            hi, lo, r = _step(hi, lo, ihi, ilo)
            idx = r & np.uint64(0xFF)
            r >>= np.uint64(8)
            rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
            x = rabs * wi_double[idx]
            if r & np.uint64(1):
                x = -x
            if rabs < ki_double[idx]:
                break  # ~99 % of draws
            if idx == 0:  # the tail beyond r
                while True:
                    hi, lo, u1 = _step(hi, lo, ihi, ilo)
                    hi, lo, u2 = _step(hi, lo, ihi, ilo)
                    xx = -ziggurat_nor_inv_r * np.log1p(-((u1 >> np.uint64(11)) * _TO_UNIT))
                    yy = -np.log1p(-((u2 >> np.uint64(11)) * _TO_UNIT))
                    if yy + yy > xx * xx:
                        tail = ziggurat_nor_r + xx
                        x = -tail if (rabs >> np.uint64(8)) & np.uint64(1) else tail
                        break
                break
            hi, lo, u = _step(hi, lo, ihi, ilo)  # the wedge
            f0, f1 = fi_double[idx - 1], fi_double[idx]
            if (f0 - f1) * ((u >> np.uint64(11)) * _TO_UNIT) + f1 < np.exp(-0.5 * x * x):
                break
        out[i] = x
    st[w, 0], st[w, 1] = hi, lo


def pcg64_state(rng: np.random.Generator) -> np.ndarray:
    """The uint64 row (state high, low, increment high, low) of a PCG64 generator."""
    if not isinstance(rng.bit_generator, np.random.PCG64):
        raise ConfigError(f"inline normals need a PCG64 generator, got {type(rng.bit_generator)}")
    s = rng.bit_generator.state["state"]
    return np.array([s["state"] >> 64, s["state"] & _U64, s["inc"] >> 64, s["inc"] & _U64],
                    np.uint64)  # fmt: skip
