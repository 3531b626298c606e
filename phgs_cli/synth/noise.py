"""Deterministic, vectorised value noise: the raw material of the procedural textures.

A lattice value is a hash of the integer cell coordinates and a seed, so a texture can be
evaluated at any set of surface points in any order and always gives the same colour, which
is what lets the source view, the target views and the simulated backbone agree exactly.

:func:`hash2`, :func:`value_noise` and :func:`fbm` run as numba kernels that do, per point,
exactly the arithmetic of their numpy reference twins (``*_numpy``), in the same order, so
their results are bit-identical (tests check it). The value-noise formula is written once,
:func:`lattice_noise`, and run by both; the twins keep their own hash and loops.
"""

from __future__ import annotations

import numba
import numpy as np

_M1 = np.uint32(0x27D4EB2D)
_M2 = np.uint32(0x165667B1)
_M3 = np.uint32(0x9E3779B1)


def seed_term(seed: int) -> np.uint32:
    return np.uint32(((int(seed) & 0xFFFFFFFF) * 0x9E3779B1) & 0xFFFFFFFF)


def hash2_numpy(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Reference twin of :func:`hash2`."""
    with np.errstate(over="ignore"):
        h = ix.astype(np.int64).astype(np.uint32) * _M1
        h ^= iy.astype(np.int64).astype(np.uint32) * _M2
        h ^= np.uint32(seed & 0xFFFFFFFF) * _M3
        h ^= h >> np.uint32(15)
        h *= np.uint32(0x2C1B3C6D)
        h ^= h >> np.uint32(12)
        h *= np.uint32(0x297A2D39)
        h ^= h >> np.uint32(15)
    return h.astype(np.float64) / 4294967296.0


def lattice_noise(u, v, seed, hash_fn):
    """Value noise at ``u, v``: the lattice values ``hash_fn(ix, iy, seed)`` of the four
    corners of each point's cell, mixed with smoothstep weights.

    Operators and ``np.floor`` / ``np.int64`` only, so the one formula serves both paths:
    :func:`value_noise_numpy` runs it on arrays with :func:`hash2_numpy`, and numba compiles
    it for :func:`noise_at` on scalars with :func:`hash_at`.
    """
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    # Smoothstep interpolation so the noise has no visible lattice creases.
    su, sv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    ju, jv = np.int64(iu), np.int64(iv)
    n00 = hash_fn(ju, jv, seed)
    n10 = hash_fn(ju + 1, jv, seed)
    n01 = hash_fn(ju, jv + 1, seed)
    n11 = hash_fn(ju + 1, jv + 1, seed)
    top = n00 + su * (n10 - n00)
    bottom = n01 + su * (n11 - n01)
    return top + sv * (bottom - top)


def value_noise_numpy(u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Reference twin of :func:`value_noise`."""
    return lattice_noise(u, v, seed, hash2_numpy)


def fbm_numpy(
    u: np.ndarray, v: np.ndarray, seed: int, octaves: int = 4, gain: float = 0.5
) -> np.ndarray:
    """Reference twin of :func:`fbm`."""
    total = np.zeros_like(u, dtype=np.float64)
    amp, norm, freq = 1.0, 0.0, 1.0
    for k in range(octaves):
        total += amp * value_noise_numpy(u * freq, v * freq, seed + 7919 * k)
        norm += amp
        amp *= gain
        freq *= 2.0
    return total / norm


@numba.njit(cache=True, nogil=True, inline="always")
def hash_at(ix, iy, sterm):
    # ix, iy: int64 lattice coordinates, wrapped to uint32 as numpy's astype does. numba
    # widens integer arithmetic to 64 bits, so every product is masked back to 32.
    mask = np.uint64(0xFFFFFFFF)
    h = ((np.uint64(ix) & mask) * np.uint64(0x27D4EB2D)) & mask
    h ^= ((np.uint64(iy) & mask) * np.uint64(0x165667B1)) & mask
    h ^= np.uint64(sterm)
    h ^= h >> np.uint64(15)
    h = (h * np.uint64(0x2C1B3C6D)) & mask
    h ^= h >> np.uint64(12)
    h = (h * np.uint64(0x297A2D39)) & mask
    h ^= h >> np.uint64(15)
    return np.float64(h) / 4294967296.0


_lattice_noise_kernel = numba.njit(cache=True, nogil=True, inline="always")(lattice_noise)


@numba.njit(cache=True, nogil=True, inline="always")
def noise_at(u, v, sterm):
    return _lattice_noise_kernel(u, v, sterm, hash_at)


@numba.njit(cache=True, nogil=True)
def _hash2_kernel(ix, iy, sterm):
    out = np.empty(ix.shape[0])
    for i in range(ix.shape[0]):
        out[i] = hash_at(np.int64(ix[i]), np.int64(iy[i]), sterm)
    return out


@numba.njit(cache=True, nogil=True)
def _value_noise_kernel(u, v, scale, sterm):
    out = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        out[i] = noise_at(u[i] * scale, v[i] * scale, sterm)
    return out


@numba.njit(cache=True, nogil=True)
def _fbm_kernel(u, v, sterms, amps, freqs, norm):
    # Octaves in the outer loop, so the inner one vectorises; each point still sums its
    # octaves in order, from 0, as fbm_numpy does.
    m = u.shape[0]
    total = np.zeros(m)
    for k in range(sterms.shape[0]):
        a, f, st = amps[k], freqs[k], sterms[k]
        for i in range(m):
            total[i] += a * noise_at(u[i] * f, v[i] * f, st)
    for i in range(m):
        total[i] = total[i] / norm
    return total


@numba.njit(cache=True, nogil=True)
def _grain_kernel(w, c0, c1, u, v, sterm1, sterm2, amount):
    # clip((c0 + w (c1 - c0)) * (1 + amount * (g - 0.5) * 2), 0, 1) per point, with
    # g = 0.6 noise(50 uv) + 0.4 noise(14 uv): the textures' two grain scales.
    m = u.shape[0]
    out = np.empty((m, 3))
    for i in range(m):
        g = 0.6 * noise_at(u[i] * 50.0, v[i] * 50.0, sterm1)
        g += 0.4 * noise_at(u[i] * 14.0, v[i] * 14.0, sterm2)
        f = 1.0 + amount * (g - 0.5) * 2.0
        for c in range(3):
            x = (c0[c] + w[i] * (c1[c] - c0[c])) * f
            # numpy's clip: NaN passes, -0.0 becomes 0.0
            if x == x:
                x = x if x > 0.0 else 0.0
                x = x if x < 1.0 else 1.0
            out[i, c] = x
    return out


def _flat(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1)


def hash2(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """[M] floats in ``[0, 1)`` from integer lattice coordinates ``ix, iy`` [M] and a seed."""
    ix, iy = np.broadcast_arrays(np.asarray(ix), np.asarray(iy))
    shape = ix.shape
    if ix.dtype.kind == "f" or iy.dtype.kind == "f":
        # Float coordinates truncate to int64 first, as ``astype`` does.
        a, b = _flat(ix), _flat(iy)
    else:
        a = np.ascontiguousarray(ix, dtype=np.int64).reshape(-1)
        b = np.ascontiguousarray(iy, dtype=np.int64).reshape(-1)
    return _hash2_kernel(a, b, seed_term(seed)).reshape(shape)


def value_noise(u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """[M] smooth noise in ``[0, 1]`` with features about one unit apart, at points ``u, v`` [M]."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    return _value_noise_kernel(_flat(u), _flat(v), 1.0, seed_term(seed)).reshape(u.shape)


def fbm(u: np.ndarray, v: np.ndarray, seed: int, octaves: int = 4, gain: float = 0.5) -> np.ndarray:
    """[M] fractal noise in about ``[0, 1]``: ``octaves`` of value noise, each twice as fine."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    amps, freqs, sterms = [], [], []
    amp, norm, freq = 1.0, 0.0, 1.0
    for k in range(octaves):
        amps.append(amp)
        freqs.append(freq)
        sterms.append(seed_term(seed + 7919 * k))
        norm += amp
        amp *= gain
        freq *= 2.0
    out = _fbm_kernel(
        _flat(u),
        _flat(v),
        np.array(sterms, dtype=np.uint32),
        np.array(amps),
        np.array(freqs),
        norm,
    )
    return out.reshape(u.shape)


def grain(
    w: np.ndarray,
    c0: np.ndarray,
    c1: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    seed: int,
    amount: float,
) -> np.ndarray:
    """[M, 3] ``clip((c0 + w (c1 - c0)) * (1 + amount * (g - 0.5) * 2), 0, 1)``: a texture's
    colour mix ``w`` [M] with its two-scale grain
    ``g = 0.6 value_noise(50 uv, seed + 1) + 0.4 value_noise(14 uv, seed + 2)``."""
    return _grain_kernel(
        _flat(w),
        np.asarray(c0, np.float64),
        np.asarray(c1, np.float64),
        _flat(u),
        _flat(v),
        seed_term(seed + 1),
        seed_term(seed + 2),
        float(amount),
    )
