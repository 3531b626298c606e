"""Deterministic, vectorised value noise: the raw material of the procedural textures.

A lattice value is a hash of the integer cell coordinates and a seed, so a texture can be
evaluated at any set of surface points in any order and always gives the same colour, which
is what lets the source view, the target views and the simulated backbone agree exactly.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint32(0x27D4EB2D)
_M2 = np.uint32(0x165667B1)
_M3 = np.uint32(0x9E3779B1)


def hash2(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """[M] floats in ``[0, 1)`` from integer lattice coordinates ``ix, iy`` [M] and a seed."""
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


def value_noise(u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """[M] smooth noise in ``[0, 1]`` with features about one unit apart, at points ``u, v`` [M]."""
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    # Smoothstep interpolation so the noise has no visible lattice creases.
    su, sv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    n00 = hash2(iu, iv, seed)
    n10 = hash2(iu + 1, iv, seed)
    n01 = hash2(iu, iv + 1, seed)
    n11 = hash2(iu + 1, iv + 1, seed)
    top = n00 + su * (n10 - n00)
    bottom = n01 + su * (n11 - n01)
    return top + sv * (bottom - top)


def fbm(u: np.ndarray, v: np.ndarray, seed: int, octaves: int = 4, gain: float = 0.5) -> np.ndarray:
    """[M] fractal noise in about ``[0, 1]``: ``octaves`` of value noise, each twice as fine."""
    total = np.zeros_like(u, dtype=np.float64)
    amp, norm, freq = 1.0, 0.0, 1.0
    for k in range(octaves):
        total += amp * value_noise(u * freq, v * freq, seed + 7919 * k)
        norm += amp
        amp *= gain
        freq *= 2.0
    return total / norm
