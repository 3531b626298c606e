"""Per-tile front-to-back compositing (numba), gsplat's rasterize_to_pixels forward.

Each tile walks its depth-sorted Gaussian list once and, for each Gaussian, visits only the
pixels where ``sigma <= log(255 o)`` (row by row, the span solved from the conic), instead of
testing every pixel of the tile against every Gaussian: the per-pixel arithmetic, thresholds and
order are gsplat's, the pixels skipped are exactly those it would skip for ``alpha < 1/255``.
A tile stops as soon as all of its pixels have terminated.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from phgs_cli.raster import _consts as K
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EY, MX, MY, OP, SMAX
from phgs_cli.raster.tiles import _row_span

TILE = K.TILE
F_HALF = np.float32(0.5)
F_ONE = np.float32(1.0)
F_ZERO = np.float32(0.0)
F_AMIN = np.float32(K.ALPHA_MIN)
F_AMAX = np.float32(K.ALPHA_MAX)
F_TMIN = np.float32(K.T_MIN)


@njit(cache=True, inline="always")
def tile_rows(my, ey, y0, th):
    """Tile-local rows [r0, r1] whose pixel centres the Gaussian's ellipse reaches."""
    r0 = max(0, int(math.ceil(my - ey - 0.5)) - y0)
    r1 = min(th - 1, int(math.floor(my + ey - 0.5)) - y0)
    return r0, r1


@njit(cache=True, inline="always")
def row_cols(mx, my, ca, cb, cc, smax, yc, x0, tw):
    """Tile-local columns [c0, c1] of pixel centres inside the ellipse on the line y = yc."""
    lo, hi = _row_span(mx, my, ca, cb, cc, smax, yc)
    c0 = max(0, int(math.ceil(lo - 0.5 - 1e-3)) - x0)
    c1 = min(tw - 1, int(math.floor(hi - 0.5 + 1e-3)) - x0)
    return c0, c1


@njit(parallel=True, cache=True, fastmath=True)
def raster_forward(proj, offsets, ids, width, height, color, trans, depth, last, pair_w):
    """Composite every tile.

    Args:
        proj: [N, 16] float32 packed projection; offsets, ids: the tile lists (``tiles``).
        color: [H, W, 3] float32 out, premultiplied colour (no background).
        trans: [H, W] float32 out, final transmittance.
        depth: [H, W] float32 out, ``sum(w z)``.
        last: [H, W] int32 out, tile-list position of each pixel's last contributor (-1: none).
        pair_w: [pairs] float32 out (zero-filled), blending-weight sum of each tile pair.
    """
    tiles_x = (width + TILE - 1) // TILE
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        ty = t // tiles_x
        tx = t - ty * tiles_x
        x0 = tx * TILE
        y0 = ty * TILE
        tw = min(TILE, width - x0)
        th = min(TILE, height - y0)
        start = offsets[t]
        end = offsets[t + 1]
        tp_ = np.ones(TILE * TILE, np.float32)
        cr = np.zeros(TILE * TILE, np.float32)
        cg = np.zeros(TILE * TILE, np.float32)
        cb_ = np.zeros(TILE * TILE, np.float32)
        cd = np.zeros(TILE * TILE, np.float32)
        lk = np.full(TILE * TILE, -1, np.int32)
        done = np.zeros(TILE * TILE, np.bool_)
        active = tw * th
        for k in range(start, end):
            if active == 0:
                break
            g = ids[k]
            mx = proj[g, MX]
            my = proj[g, MY]
            ca = proj[g, CA]
            cb = proj[g, CB]
            cc = proj[g, CC]
            op = proj[g, OP]
            r = proj[g, CR]
            gr = proj[g, CG]
            bl = proj[g, CBL]
            z = proj[g, DZ]
            smax = np.float64(proj[g, SMAX])
            r0, r1 = tile_rows(np.float64(my), np.float64(proj[g, EY]), y0, th)
            wsum = F_ZERO
            kk = np.int32(k - start)
            for iy in range(r0, r1 + 1):
                c0, c1 = row_cols(
                    np.float64(mx), np.float64(my), np.float64(ca), np.float64(cb),
                    np.float64(cc), smax, y0 + iy + 0.5, x0, tw,
                )  # fmt: skip
                dy = np.float32(y0 + iy) + F_HALF - my
                base = iy * TILE
                for ix in range(c0, c1 + 1):
                    p = base + ix
                    if done[p]:
                        continue
                    dx = np.float32(x0 + ix) + F_HALF - mx
                    sigma = F_HALF * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sigma < F_ZERO:
                        continue
                    alpha = min(F_AMAX, op * np.exp(-sigma))
                    if alpha < F_AMIN:
                        continue
                    tcur = tp_[p]
                    nt = tcur * (F_ONE - alpha)
                    if nt <= F_TMIN:
                        done[p] = True
                        active -= 1
                        continue
                    w = alpha * tcur
                    cr[p] += w * r
                    cg[p] += w * gr
                    cb_[p] += w * bl
                    cd[p] += w * z
                    tp_[p] = nt
                    lk[p] = kk
                    wsum += w
            pair_w[k] = wsum
        for iy in range(th):
            for ix in range(tw):
                p = iy * TILE + ix
                yy = y0 + iy
                xx = x0 + ix
                color[yy, xx, 0] = cr[p]
                color[yy, xx, 1] = cg[p]
                color[yy, xx, 2] = cb_[p]
                depth[yy, xx] = cd[p]
                trans[yy, xx] = tp_[p]
                last[yy, xx] = lk[p]


@njit(cache=True)
def reduce_pairs(ids, pair_vals, n):
    """Sum per-pair values [pairs] or [pairs, C] into per-Gaussian float64 [n] or [n, C]."""
    if pair_vals.ndim == 1:
        out1 = np.zeros(n, np.float64)
        for k in range(ids.shape[0]):
            out1[ids[k]] += pair_vals[k]
        return out1.reshape(n, 1)
    c = pair_vals.shape[1]
    out = np.zeros((n, c), np.float64)
    for k in range(ids.shape[0]):
        g = ids[k]
        for j in range(c):
            out[g, j] += pair_vals[k, j]
    return out
