"""A stable argsort of unsigned 32-bit keys: three LSD counting passes (:func:`argsort_u32`).

numpy's stable argsort is a merge sort of the whole key; three passes of 11-bit digits
(2048 buckets, which stay in L1) cover 32 bits in linear time. The rasterizer sorts depths
by their float32 bit patterns with it, the merge its Morton codes.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def argsort_u32(keys: np.ndarray) -> np.ndarray:
    """[M] int32: the stable argsort of the [M] uint32 ``keys`` (ties in index order)."""
    bits = np.ascontiguousarray(keys, dtype=np.uint32)
    idx = np.arange(bits.shape[0], dtype=np.int32)
    tmp = np.empty_like(idx)
    count = np.empty(2049, np.int64)
    for shift in (0, 11, 22):
        _radix_pass(bits, idx, tmp, count, shift)
        idx, tmp = tmp, idx
    return idx


@njit(cache=True)
def _radix_pass(bits, src, dst, count, shift):
    """One stable counting pass: ``src`` [M] int32 ordered by the 11-bit digit of ``bits``
    at ``shift`` into ``dst``; ``count`` [2049] int64 scratch. The arrays come in allocated,
    so the kernel compiles no numpy allocation."""
    m = src.shape[0]
    for d in range(2049):
        count[d] = 0
    for i in range(m):
        count[((bits[src[i]] >> shift) & 0x7FF) + 1] += 1
    for d in range(2048):
        count[d + 1] += count[d]
    for i in range(m):
        j = src[i]
        d = (bits[j] >> shift) & 0x7FF
        dst[count[d]] = j
        count[d] += 1


# The compiled kernel, for compile counts (tests).
KERNELS = (_radix_pass,)
