"""Depth ranks inside each source pixel's run of Gaussians, for files whose runs are not in
depth order (:func:`phgs_cli.reduce.pixels._depth_ranks`): a kernel in a module of its own,
compiled only by the files that need it."""

from __future__ import annotations

import numpy as np
from numba import njit

# Runs up to this long are insertion-sorted in the kernel; longer ones (many Gaussians in one
# pixel) by numpy: numba's own sorts compile slowly, and a first run would pay that.
SHORT_RUN = 32


def rank_runs(order, keys, z, layer) -> None:
    """``layer[order[a + r]] = r`` for each run ``[a, b)`` of equal ``keys``, the run ordered
    stably by ``z`` first.

    Args:
        order: [M] int64 Gaussian indices sorted (stably) by ``keys``; reordered in place.
        keys: [M] uint64 their pixel keys, sorted.
        z: [N] float64 depths. layer: [N] int32 out.
    """
    # Each crowd holds more than SHORT_RUN entries: at most len(order) // (SHORT_RUN + 1).
    bounds = np.empty(2 * (len(order) // (SHORT_RUN + 1)) + 2, dtype=np.int64)
    for c in range(_rank_runs(order, keys, z, layer, bounds)):
        a, b = bounds[2 * c], bounds[2 * c + 1]
        run = order[a:b][np.argsort(z[order[a:b]], kind="stable")]
        layer[run] = np.arange(b - a, dtype=np.int32)


@njit(cache=True)
def _rank_runs(order, keys, z, layer, bounds):
    """The short runs ranked; the bounds of the longer ones into ``bounds`` (pairs), their
    count returned."""
    n = order.shape[0]
    crowds = 0
    a = 0
    while a < n:
        b = a + 1
        while b < n and keys[b] == keys[a]:
            b += 1
        if b - a > SHORT_RUN:
            bounds[2 * crowds] = a
            bounds[2 * crowds + 1] = b
            crowds += 1
        else:
            for i in range(a + 1, b):
                g = order[i]
                j = i
                while j > a and z[order[j - 1]] > z[g]:
                    order[j] = order[j - 1]
                    j -= 1
                order[j] = g
            for r in range(b - a):
                layer[order[a + r]] = r
        a = b
    return crowds
