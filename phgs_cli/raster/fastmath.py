"""A vectorisable float32 ``exp`` for the pixel loops.

numba calls libm's scalar ``expf`` (no SVML here), which both costs ~9 ns and stops LLVM from
vectorising the pixel loops. This is Cephes' ``expf`` (range reduction by ln 2, degree-6
polynomial, exponent assembled from bits): about 1 ulp, branch-free.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

_LOG2E = np.float32(1.44269504088896341)
_LN2_HI = np.float32(0.693359375)
_LN2_LO = np.float32(-2.12194440e-4)
_P0 = np.float32(1.9875691500e-4)
_P1 = np.float32(1.3981999507e-3)
_P2 = np.float32(8.3334519073e-3)
_P3 = np.float32(4.1665795894e-2)
_P4 = np.float32(1.6666665459e-1)
_P5 = np.float32(5.0000001201e-1)
_ONE = np.float32(1.0)
_HALF = np.float32(0.5)
_LO = np.float32(-60.0)
_HI = np.float32(0.0)


@intrinsic
def _bits_to_f32(typingctx, x):
    """Reinterpret the low 32 bits of an integer as a float32."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        v = args[0]
        if v.type.width != 32:
            v = builder.trunc(v, ir.IntType(32))
        return builder.bitcast(v, ir.FloatType())

    return types.float32(x), codegen


@njit(cache=True, inline="always", fastmath=True)
def exp_neg(x):
    """``exp(x)`` for float32 ``x`` clamped to [-60, 0].

    Below -60 alpha < 1/255 anyway; the clamp keeps products such as ``opacity * exp`` out of
    the slow denormal range.
    """
    x = min(max(x, _LO), _HI)
    n = np.floor(x * _LOG2E + _HALF)
    r = x - n * _LN2_HI - n * _LN2_LO
    p = ((((_P0 * r + _P1) * r + _P2) * r + _P3) * r + _P4) * r + _P5
    e = p * r * r + r + _ONE
    return e * _bits_to_f32((np.int32(n) + 127) << 23)
