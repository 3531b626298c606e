"""Bit-packing helpers shared by the quantised formats: Morton order, unorm fields,
smallest-three quaternions."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _spread10(v):
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    return (v | (v << 2)) & 0x09249249


@numba.njit(cache=True, nogil=True)
def _morton_codes(means, lo, scale):
    out = np.empty(len(means), dtype=np.uint32)
    for i in range(len(means)):
        code = 0
        for a in range(3):
            q = (means[i, a] - lo[a]) * scale[a]
            q = 0.0 if not q > 0.0 else (1023.0 if q > 1023.0 else q)
            code |= _spread10(np.int64(q)) << a
        out[i] = code
    return out


@numba.njit(cache=True, nogil=True)
def unit_quat_largest(wxyz, out, xyzw):
    """Normalise the w-first quaternion ``wxyz`` [4] into ``out`` [4] (identity if zero), in
    x, y, z, w order if ``xyzw``, and return the index of its largest |component| and the
    sign that makes that one positive."""
    if xyzw:
        a, b, c, d = (
            np.float64(wxyz[1]),
            np.float64(wxyz[2]),
            np.float64(wxyz[3]),
            np.float64(wxyz[0]),
        )
    else:
        a, b, c, d = (
            np.float64(wxyz[0]),
            np.float64(wxyz[1]),
            np.float64(wxyz[2]),
            np.float64(wxyz[3]),
        )
    norm = np.sqrt(a * a + b * b + c * c + d * d)
    if not norm > 0:
        a, b, c, d, norm = (0.0, 0.0, 0.0, 1.0, 1.0) if xyzw else (1.0, 0.0, 0.0, 0.0, 1.0)
    out[0], out[1], out[2], out[3] = a / norm, b / norm, c / norm, d / norm
    largest = 0
    for i in range(1, 4):
        if abs(out[i]) > abs(out[largest]):
            largest = i
    return largest, (-1.0 if out[largest] < 0 else 1.0)


def morton_order(means: np.ndarray) -> np.ndarray:
    """[N] permutation sorting [N, 3] centres along a 10-bit-per-axis Z-order curve.

    Neighbours on the curve are neighbours in space, so fixed-size runs of the sorted set
    span small boxes (tight chunk bounds) and images of it compress well.
    """
    means = np.ascontiguousarray(means, dtype=np.float32)
    lo = np.nanmin(means, axis=0).astype(np.float64)
    span = np.nanmax(means, axis=0) - lo
    span[~(span > 0)] = 1.0
    # Ties (Gaussians in one cell) keep an arbitrary but deterministic order.
    return np.argsort(_morton_codes(means, lo, 1023.0 / span))


def write_order(gs) -> np.ndarray:
    """The order the Morton-ordered writers store ``gs`` in (Morton order of the centres)."""
    return morton_order(gs.means)


def u8(x: np.ndarray) -> np.ndarray:
    """Round to the nearest integer in [0, 255]."""
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def unpack_unorm(u: np.ndarray, bits: int) -> np.ndarray:
    """The low ``bits`` bits of ``u`` as float32 in [0, 1]."""
    t = (1 << bits) - 1
    return (u & np.uint32(t)).astype(np.float32) / np.float32(t)


def normalised_quats(q: np.ndarray) -> np.ndarray:
    """[N, 4] unit quaternions (a zero quaternion becomes the identity, same order)."""
    q = q.astype(np.float32)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    ident = np.zeros_like(q)
    ident[:, 0] = 1.0
    return np.divide(q, norm, out=ident, where=norm > 0)


def smallest_three(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit [N, 4] quaternions as (index of the largest |component|, the other three [N, 3]
    in component order, sign chosen so the dropped component is positive)."""
    q = normalised_quats(q)
    largest = np.argmax(np.abs(q), axis=1)
    rows = np.arange(len(q))
    q *= np.where(q[rows, largest] < 0, -1.0, 1.0).astype(np.float32)[:, None]
    keep = np.ones_like(q, dtype=bool)
    keep[rows, largest] = False
    return largest, q[keep].reshape(len(q), 3)


def from_smallest_three(largest: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Inverse of :func:`smallest_three`: [N, 4] unit quaternions."""
    n = len(rest)
    q = np.empty((n, 4), np.float32)
    keep = np.ones((n, 4), dtype=bool)
    keep[np.arange(n), largest] = False
    q[keep] = rest.reshape(-1)
    q[np.arange(n), largest] = np.sqrt(np.maximum(0.0, 1.0 - (rest * rest).sum(axis=1)))
    return q


def logit(p: np.ndarray) -> np.ndarray:
    """Inverse sigmoid, clamped off 0 and 1 as splat-transform's readers do."""
    p = np.clip(p.astype(np.float32), 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))
