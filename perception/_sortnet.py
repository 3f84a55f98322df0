"""A 32-input sorting network (Batcher's odd-even merge sort, 191 compare-exchanges), compiled by numba.

Straight-line ``min``/``max`` on 32 values in registers has no data-dependent branches: sorting the
<= 32 candidate distances of a k-NN query this way took ~100 ns against ~250 ns for the
bucket-and-insertion selection (perception.outliers).

The network is emitted as LLVM IR by a numba ``intrinsic`` (32 loads, 191 pairs of compare-and-select,
32 stores), not as 400 lines of Python: numba's type inference and lowering of the equivalent
generated Python function (``v_i, v_j = min(v_i, v_j), max(v_i, v_j)`` per pair) took ~3.5 s of its
first compile, the IR takes milliseconds. Each compare-exchange is numba's own ``min``/``max`` of two
floats (``min(a, b) = b if b < a else a``, ``max(a, b) = b if b > a else a``), so the values are the
ones that Python function gave, bit for bit.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

#: inputs of :func:`sort32`.
WIDTH = 32


def batcher_pairs(n: int) -> list[tuple[int, int]]:
    """The compare-exchange pairs ``(i, j)``, ``i < j``, of Batcher's odd-even merge sort of ``n = 2^p`` inputs."""
    pairs = []
    p = 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return pairs


PAIRS = tuple(batcher_pairs(WIDTH))


@intrinsic
def _network(typingctx, buf, nb, out):
    """``out[:WIDTH]``: the network applied to ``buf[i] if i < nb else +inf`` (C-contiguous float64 arrays)."""
    ok = all(isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == 1 and a.layout == "C"
             for a in (buf, out))
    if not (ok and isinstance(nb, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        bufv, nbv, outv = args
        src = context.make_array(buf)(context, builder, bufv).data
        dst = context.make_array(out)(context, builder, outv).data
        f64 = ir.DoubleType()
        inf = ir.Constant(f64, float("inf"))
        nbv = context.cast(builder, nbv, nb, types.int64)
        v = []
        for i in range(WIDTH):
            x = builder.load(builder.gep(src, [ir.Constant(ir.IntType(64), i)]))
            v.append(builder.select(builder.icmp_signed("<", ir.Constant(ir.IntType(64), i), nbv), x, inf))
        for i, j in PAIRS:
            a, b = v[i], v[j]
            v[i] = builder.select(builder.fcmp_ordered("<", b, a), b, a)  # min(a, b)
            v[j] = builder.select(builder.fcmp_ordered(">", b, a), b, a)  # max(a, b)
        for i in range(WIDTH):
            builder.store(v[i], builder.gep(dst, [ir.Constant(ir.IntType(64), i)]))
        return context.get_dummy_value()

    return types.void(buf, nb, out), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def sort32(buf, nb, out):
    """``out[:nb]``: ``buf[:nb]`` ascending, ``out[nb:32]`` +inf (``nb <= 32``; ``buf``, ``out``: C-contiguous
    float64, >= 32 slots; ``buf[nb:32]`` is read but not used)."""
    _network(buf, nb, out)
