"""Procedural surface textures, evaluated at surface coordinates in metres.

Each texture maps ``uv`` [M, 2] (metres along the surface) to an albedo [M, 3] in ``[0, 1]``.
The kinds cover what makes single-view compaction hard or easy: flat regions (plaster,
gradients), sharp periodic edges (stripes, checkers, tiles), noise at several scales, and
text-like glyph rows whose detail is near the pixel size.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numba
import numpy as np

from phgs_cli.synth.noise import (
    fbm_numpy,
    grain,
    hash2_numpy,
    hash_at,
    noise_at,
    seed_term,
    value_noise_numpy,
)

KINDS = ("plaster", "stripes", "checker", "tiles", "gradient", "wood", "text")


@dataclass(frozen=True)
class Texture:
    """A procedural texture.

    Attributes:
        kind: one of :data:`KINDS`.
        c0: [3] base colour.
        c1: [3] second colour (stripes, checkers, ink, grout ...).
        scale: the pattern's characteristic length in metres (period, cell or glyph size).
        angle: pattern direction in radians (stripes, gradients, wood grain).
        seed: noise seed.
        grain: amplitude of the fine multiplicative albedo noise every kind carries.
    """

    kind: str
    c0: tuple
    c1: tuple
    scale: float
    angle: float = 0.0
    seed: int = 0
    grain: float = 0.25
    params: dict = field(default_factory=dict)

    def albedo(self, uv: np.ndarray) -> np.ndarray:
        """[M, 3] albedo at surface coordinates ``uv`` [M, 2] (metres).

        Numba kernels do the per-point work (bit-identical to :meth:`albedo_numpy`, which
        tests check); wood's sine stays numpy's.
        """
        u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
        c0, c1 = np.asarray(self.c0, dtype=np.float64), np.asarray(self.c1, dtype=np.float64)
        kind = self.kind
        if kind == "wood":
            # The kernel gives the sine's argument; numpy's sine and power round their own way.
            w = 0.5 + 0.5 * np.sin(_weight(self, u, v))
            w = w**3
        elif kind in _KIND_ID:
            w = _weight(self, u, v)
        else:
            raise ValueError(f"unknown texture kind {kind!r}")
        if self.grain:
            # Two grain scales (about 2 cm and 7 cm): real surfaces are never perfectly flat.
            return grain(w, c0, c1, u, v, self.seed, self.grain)
        rgb = c0 + w[:, None] * (c1 - c0)
        return np.clip(rgb, 0.0, 1.0)

    def albedo_numpy(self, uv: np.ndarray) -> np.ndarray:
        """Reference twin of :meth:`albedo`, all numpy."""
        u, v = uv[:, 0], uv[:, 1]
        c0, c1 = np.asarray(self.c0, dtype=np.float64), np.asarray(self.c1, dtype=np.float64)
        ca, sa = np.cos(self.angle), np.sin(self.angle)
        s = u * ca + v * sa  # along the pattern direction
        t = -u * sa + v * ca
        sc = self.scale
        kind = self.kind
        if kind == "plaster":
            w = fbm_numpy(u / sc, v / sc, self.seed, octaves=4)
            w = np.clip((w - 0.5) * 2.2 + 0.5, 0, 1)
        elif kind == "stripes":
            duty = self.params.get("duty", 0.5)
            w = (np.mod(s / sc, 1.0) < duty).astype(np.float64)
            w = 0.85 * w + 0.15 * fbm_numpy(u / (4 * sc), v / (4 * sc), self.seed, octaves=3)
        elif kind == "checker":
            w = (np.mod(np.floor(s / sc) + np.floor(t / sc), 2) > 0).astype(np.float64)
        elif kind == "tiles":
            gs = self.params.get("grout", 0.08)
            fu, fv = np.mod(s / sc, 1.0), np.mod(t / sc, 1.0)
            grout = (fu < gs) | (fv < gs)
            tile = hash2_numpy(np.floor(s / sc), np.floor(t / sc), self.seed)
            w = np.where(grout, 1.0, 0.25 * tile)
        elif kind == "gradient":
            w = np.clip(s / sc + 0.5, 0, 1)
            w = 0.8 * w + 0.2 * fbm_numpy(u / sc, v / sc, self.seed, octaves=3)
        elif kind == "wood":
            warp = fbm_numpy(s / (6 * sc), t / (0.7 * sc), self.seed, octaves=4)
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (t / sc + 3.0 * warp))
            w = w**3
        elif kind == "text":
            w = _text_ink_numpy(u, v, sc, self.seed)
        else:
            raise ValueError(f"unknown texture kind {kind!r}")
        rgb = c0 + w[:, None] * (c1 - c0)
        if self.grain:
            g = 0.6 * value_noise_numpy(u * 50.0, v * 50.0, self.seed + 1)
            g += 0.4 * value_noise_numpy(u * 14.0, v * 14.0, self.seed + 2)
            rgb = rgb * (1.0 + self.grain * (g[:, None] - 0.5) * 2.0)
        return np.clip(rgb, 0.0, 1.0)


def _text_ink_numpy(u: np.ndarray, v: np.ndarray, glyph: float, seed: int) -> np.ndarray:
    """[M] 1 where a text-like glyph has ink: rows of random 3x5 bitmaps with word gaps."""
    cell_w, line_h = glyph, glyph * 1.6
    col, row = np.floor(u / cell_w), np.floor(v / line_h)
    bu = np.floor(np.mod(u / cell_w, 1.0) * 4).astype(np.int64)  # 0..2 glyph, 3 spacing
    bv = np.floor(np.mod(v / line_h, 1.0) * 8).astype(np.int64)  # 0..4 glyph, 5..7 leading
    in_glyph = (bu < 3) & (bv < 5)
    space = hash2_numpy(col, row, seed + 11) < 0.18
    # Ragged line ends: each line stops at a random column of its 40-column block.
    line_len = 12 + np.floor(hash2_numpy(np.floor(col / 40), row, seed + 23) * 28)
    ends = np.mod(col, 40) > line_len
    paragraph_gap = hash2_numpy(row, row * 0 + 5, seed + 31) < 0.12
    bit = hash2_numpy(col * 16 + bu * 5 + bv, row, seed + 41) < 0.55
    return (in_glyph & bit & ~space & ~ends & ~paragraph_gap).astype(np.float64)


# What the weight kernel computes per kind: ``w`` (for wood, the argument of its sine).
_KIND_ID = {
    "plaster": 0,
    "stripes": 1,
    "checker": 2,
    "tiles": 3,
    "gradient": 4,
    "text": 5,
    "wood": 6,  # the phase of its sine
}


def _weight(tex: Texture, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    kind, seed = tex.kind, tex.seed
    param = 0.0
    if kind == "stripes":
        param = float(tex.params.get("duty", 0.5))
    elif kind == "tiles":
        param = float(tex.params.get("grout", 0.08))
    if kind == "text":
        seeds = [seed + 11, seed + 23, seed + 31, seed + 41]
    elif kind == "tiles":
        seeds = [seed]
    else:
        seeds = [seed + 7919 * k for k in range(4 if kind in ("plaster", "wood") else 3)]
    # fbm's octave amplitudes, frequencies and normaliser, as fbm computes them
    amps, freqs = [], []
    amp, norm, freq = 1.0, 0.0, 1.0
    for _ in seeds:
        amps.append(amp)
        freqs.append(freq)
        norm += amp
        amp *= 0.5
        freq *= 2.0
    return _weight_kernel(
        _KIND_ID[kind],
        u,
        v,
        float(np.cos(tex.angle)),
        float(np.sin(tex.angle)),
        float(tex.scale),
        param,
        np.array([seed_term(x) for x in seeds], dtype=np.uint32),
        np.array(amps),
        np.array(freqs),
        norm,
    )


@numba.njit(cache=True, nogil=True, inline="always")
def _npmod(a, b):
    # numpy's float ``mod`` (npy_divmod): fmod, then the sign of the divisor.
    mod = np.fmod(a, b)
    if mod != 0.0:
        if (b < 0) != (mod < 0):
            mod += b
    else:
        mod = np.copysign(0.0, b)
    return mod


@numba.njit(cache=True, nogil=True, inline="always")
def _mod1(x):
    # numpy's ``mod(x, 1.0)`` without the fmod call: both are the exact fractional part
    # rounded once (and +0.0 for integers), so they agree bit for bit.
    return x - np.floor(x)


@numba.njit(cache=True, nogil=True, inline="always")
def _clip01(x):
    # numpy's clip, for a non-NaN x
    x = x if x > 0.0 else 0.0
    return x if x < 1.0 else 1.0


@numba.njit(cache=True, nogil=True)
def _fbm_div(u, v, div_u, div_v, sterms, amps, freqs, norm):
    # fbm(u / div_u, v / div_v): octaves in the outer loop, so the inner one vectorises; each
    # point still sums its octaves in order, from 0.
    m = u.shape[0]
    total = np.zeros(m)
    for k in range(sterms.shape[0]):
        a, f, st = amps[k], freqs[k], sterms[k]
        for i in range(m):
            total[i] += a * noise_at((u[i] / div_u) * f, (v[i] / div_v) * f, st)
    for i in range(m):
        total[i] = total[i] / norm
    return total


@numba.njit(cache=True, nogil=True)
def _weight_kernel(kind, u, v, ca, sa, sc, param, sterms, amps, freqs, norm):
    """Per point, exactly the numpy expressions of :meth:`Texture.albedo_numpy`'s ``w``."""
    m = u.shape[0]
    if kind == 0:  # plaster
        w = _fbm_div(u, v, sc, sc, sterms, amps, freqs, norm)
        for i in range(m):
            w[i] = _clip01((w[i] - 0.5) * 2.2 + 0.5)
    elif kind == 1:  # stripes
        w = _fbm_div(u, v, 4 * sc, 4 * sc, sterms, amps, freqs, norm)
        for i in range(m):
            s = u[i] * ca + v[i] * sa
            on = 1.0 if _mod1(s / sc) < param else 0.0
            w[i] = 0.85 * on + 0.15 * w[i]
    elif kind == 2:  # checker
        w = np.empty(m)
        for i in range(m):
            s = u[i] * ca + v[i] * sa
            t = -u[i] * sa + v[i] * ca
            w[i] = 1.0 if _npmod(np.floor(s / sc) + np.floor(t / sc), 2.0) > 0 else 0.0
    elif kind == 3:  # tiles
        w = np.empty(m)
        for i in range(m):
            s = u[i] * ca + v[i] * sa
            t = -u[i] * sa + v[i] * ca
            tile = hash_at(np.int64(np.floor(s / sc)), np.int64(np.floor(t / sc)), sterms[0])
            grout = _mod1(s / sc) < param or _mod1(t / sc) < param
            w[i] = 1.0 if grout else 0.25 * tile
    elif kind == 4:  # gradient
        w = _fbm_div(u, v, sc, sc, sterms, amps, freqs, norm)
        for i in range(m):
            s = u[i] * ca + v[i] * sa
            w[i] = 0.8 * _clip01(s / sc + 0.5) + 0.2 * w[i]
    elif kind == 6:  # wood: 2 pi (t / sc + 3 warp)
        s, t = np.empty(m), np.empty(m)
        for i in range(m):
            s[i] = u[i] * ca + v[i] * sa
            t[i] = -u[i] * sa + v[i] * ca
        w = _fbm_div(s, t, 6 * sc, 0.7 * sc, sterms, amps, freqs, norm)
        two_pi = 2 * np.pi
        for i in range(m):
            w[i] = two_pi * (t[i] / sc + 3.0 * w[i])
    else:  # text
        w = np.empty(m)
        cell_w, line_h = sc, sc * 1.6
        for i in range(m):
            col, row = np.floor(u[i] / cell_w), np.floor(v[i] / line_h)
            bu = np.int64(np.floor(_mod1(u[i] / cell_w) * 4))
            bv = np.int64(np.floor(_mod1(v[i] / line_h) * 8))
            ink = bu < 3 and bv < 5
            if ink:
                ic, ir = np.int64(col), np.int64(row)
                space = hash_at(ic, ir, sterms[0]) < 0.18
                h = hash_at(np.int64(np.floor(col / 40)), ir, sterms[1])
                ends = _npmod(col, 40.0) > 12 + np.floor(h * 28)
                gap = hash_at(ir, np.int64(row * 0 + 5), sterms[2]) < 0.12
                glyph_bit = np.int64(col * 16 + np.float64(bu * 5) + np.float64(bv))
                bit = hash_at(glyph_bit, ir, sterms[3]) < 0.55
                ink = bit and not space and not ends and not gap
            w[i] = 1.0 if ink else 0.0
    return w


def _hsv(h: float, s: float, v: float) -> tuple:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))


def random_colour(rng: np.random.Generator, role: str) -> tuple:
    """An interior-plausible colour for a ``role``: wall, floor, ceiling, furniture, accent."""
    if role == "wall":
        return _hsv(rng.uniform(0.05, 0.6), rng.uniform(0.03, 0.3), rng.uniform(0.6, 0.93))
    if role == "ceiling":
        return _hsv(rng.uniform(0.05, 0.15), rng.uniform(0.0, 0.08), rng.uniform(0.78, 0.95))
    if role == "floor":
        return _hsv(rng.uniform(0.03, 0.12), rng.uniform(0.25, 0.7), rng.uniform(0.25, 0.7))
    if role == "accent":
        return _hsv(rng.uniform(0, 1), rng.uniform(0.5, 0.95), rng.uniform(0.4, 0.95))
    return _hsv(rng.uniform(0, 1), rng.uniform(0.15, 0.8), rng.uniform(0.2, 0.9))


def _contrast(rng: np.random.Generator, c: tuple, amount: float) -> tuple:
    """A second colour near ``c``: darker or lighter by ``amount`` with a small hue shift."""
    h, s, v = colorsys.rgb_to_hsv(*c)
    dv = amount if v < 0.5 else -amount
    return _hsv(
        h + rng.uniform(-0.06, 0.06),
        np.clip(s + rng.uniform(-0.2, 0.2), 0, 1),
        float(np.clip(v + dv, 0.02, 1.0)),
    )


# Per kind: the range of the second colour's contrast, the range of the scale, and a
# parameter's name and range (or None). Tiles are axis-aligned and wood takes a floor colour.
_RANDOM_SPECS = {
    "plaster": ((0.25, 0.55), (0.03, 0.3), None),
    "stripes": ((0.2, 0.5), (0.04, 0.3), ("duty", 0.2, 0.6)),
    "checker": ((0.3, 0.6), (0.06, 0.35), None),
    "tiles": ((0.2, 0.5), (0.15, 0.5), ("grout", 0.03, 0.1)),
    "gradient": ((0.2, 0.5), (0.8, 4.0), None),
    "wood": ((0.1, 0.3), (0.03, 0.12), None),
}


def random_texture(rng: np.random.Generator, role: str, kinds: tuple | None = None) -> Texture:
    """A random texture for a surface ``role`` (wall, floor, ceiling, furniture, accent, inset)."""
    if kinds is None:
        kinds = {
            "wall": ("plaster", "stripes", "gradient", "plaster", "tiles", "checker"),
            "ceiling": ("plaster", "gradient"),
            "floor": ("wood", "tiles", "checker", "plaster", "wood"),
            "furniture": ("plaster", "wood", "stripes", "checker", "gradient", "text", "tiles"),
            "inset": ("text", "checker", "stripes", "gradient", "plaster", "wood"),
        }.get(role, KINDS)
    kind = str(rng.choice(kinds))
    c0 = random_colour(rng, "furniture" if role == "inset" else role)
    seed = int(rng.integers(0, 2**31 - 1))
    angle = float(rng.choice([0.0, np.pi / 2, rng.uniform(0, np.pi)]))
    if kind in _RANDOM_SPECS:
        contrast, scale, param = _RANDOM_SPECS[kind]
        if kind == "wood":
            c0 = random_colour(rng, "floor")
        # The draws stay in this order (contrast, its hue and saturation, scale, parameter),
        # so that a seed gives the same texture.
        c1 = _contrast(rng, c0, rng.uniform(*contrast))
        sc = float(rng.uniform(*scale))
        params = {} if param is None else {param[0]: float(rng.uniform(*param[1:]))}
        return Texture(kind, c0, c1, sc, 0.0 if kind == "tiles" else angle, seed, params=params)
    # text: dark ink on a light page or light ink on a dark board
    paper = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.2), rng.uniform(0.75, 0.97))
    ink = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.8), rng.uniform(0.02, 0.3))
    if rng.uniform() < 0.3:
        paper, ink = ink, paper
    return Texture(kind, paper, ink, float(rng.uniform(0.012, 0.04)), 0.0, seed)
