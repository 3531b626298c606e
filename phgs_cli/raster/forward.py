"""Per-tile front-to-back compositing (numba), gsplat's rasterize_to_pixels forward.

Each tile walks its depth-sorted Gaussian list once; for each Gaussian it visits only the rows
and the 8- or 16-pixel window of columns that its ellipse ``sigma <= log(255 o)`` reaches
(outside it alpha < 1/255, so gsplat would skip those pixels too), evaluating the window as one
branch-free vector. The per-pixel arithmetic, thresholds and order are gsplat's. A tile stops
once all of its pixels have terminated.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from phgs_cli.raster import _consts as K
from phgs_cli.raster._fastmath import exp_neg
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EX, EY, MX, MY, OP

TILE = K.TILE
F_HALF = np.float32(0.5)
F_ONE = np.float32(1.0)
F_ZERO = np.float32(0.0)
F_AMIN = np.float32(K.ALPHA_MIN)
F_AMAX = np.float32(K.ALPHA_MAX)
F_TMIN = np.float32(K.T_MIN)
F_FAR = np.float32(1e6)


@njit(cache=True, inline="always")
def tile_rows(my, ey, y0, th):
    """Tile-local rows [r0, r1] whose pixel centres the Gaussian's ellipse reaches."""
    r0 = max(0, int(math.ceil(my - ey - 0.5)) - y0)
    r1 = min(th - 1, int(math.floor(my + ey - 0.5)) - y0)
    return r0, r1


@njit(cache=True, inline="always", fastmath=True)
def _composite_lanes(lo, n_lanes, pxc, iy, dy, mx, ca, cb, cc, op, r, gr, bl, z, kk,
                     tp, cr, cg, cb_, cd, lk):  # fmt: skip
    """Composite one Gaussian into lanes [lo, lo + n_lanes) of one tile row; returns sum(w).

    Branch-free so that LLVM vectorises it: every lane is evaluated and the gsplat tests
    (sigma >= 0, alpha >= 1/255, pixel still running, next T > 1e-4) select the update. A
    pixel that stops stores its transmittance negated, which marks it done. (Row views would
    cost reference-count updates per row, hence the 2D indexing.)
    """
    wsum = F_ZERO
    ccdy2 = cc * dy * dy
    # Unsigned indices: numba then emits no negative-index wraparound, which would block
    # LLVM's vectoriser.
    for ix in range(np.uint64(lo), np.uint64(lo + n_lanes)):
        dx = pxc[ix] - mx
        sigma = F_HALF * (ca * dx * dx + ccdy2) + cb * dx * dy
        alpha = min(F_AMAX, op * exp_neg(-sigma))
        tcur = tp[iy, ix]
        nt = tcur * (F_ONE - alpha)
        valid = (tcur > F_ZERO) & (sigma >= F_ZERO) & (alpha >= F_AMIN)
        use = valid & (nt > F_TMIN)
        stop = valid & (nt <= F_TMIN)
        w = alpha * tcur if use else F_ZERO
        cr[iy, ix] += w * r
        cg[iy, ix] += w * gr
        cb_[iy, ix] += w * bl
        cd[iy, ix] += w * z
        lv = lk[iy, ix]
        tp[iy, ix] = nt if use else (-tcur if stop else tcur)
        lk[iy, ix] = kk if use else lv
        wsum += w
    return wsum


@njit(cache=True, fastmath=True)
def _forward_tiles(first, step, proj, offsets, ids, width, height, color, trans, depth, last,
                   pair_w):  # fmt: skip
    """Composite tiles ``first, first + step, ...``.

    The tile loop lives in a plain (non-parallel) function: numba's parfor lowering keeps LLVM
    from vectorising the lane loop, so the parallel driver only hands out tile strides.
    """
    tiles_x = (width + TILE - 1) // TILE
    n_tiles = offsets.shape[0] - 1
    for t in range(first, n_tiles, step):
        ty = t // tiles_x
        tx = t - ty * tiles_x
        x0 = tx * TILE
        y0 = ty * TILE
        tw = min(TILE, width - x0)
        th = min(TILE, height - y0)
        start = offsets[t]
        end = offsets[t + 1]
        tp = np.ones((TILE, TILE), np.float32)
        cr = np.zeros((TILE, TILE), np.float32)
        cg = np.zeros((TILE, TILE), np.float32)
        cb_ = np.zeros((TILE, TILE), np.float32)
        cd = np.zeros((TILE, TILE), np.float32)
        lk = np.full((TILE, TILE), -1, np.int32)
        # Columns past the image edge sit far away, so no Gaussian ever reaches them.
        pxc = np.empty(TILE, np.float32)
        for ix in range(TILE):
            pxc[ix] = np.float32(x0 + ix) + F_HALF if ix < tw else F_FAR
        if th < TILE:
            tp[th:] = -F_ONE  # rows past the image edge count as done
        for k in range(start, end):
            # Stop the tile once every pixel has terminated (checked now and then: cheap).
            if (k - start) % 32 == 31:
                running = False
                for iy in range(th):
                    for ix in range(tw):
                        running |= tp[iy, ix] > F_ZERO
                if not running:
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
            ex = np.float64(proj[g, EX])
            r0, r1 = tile_rows(np.float64(my), np.float64(proj[g, EY]), y0, th)
            c0 = max(0, int(math.ceil(mx - ex - 0.5)) - x0)
            c1 = min(TILE - 1, int(math.floor(mx + ex - 0.5)) - x0)
            # One 8-lane vector covers most footprints; otherwise the whole 16-pixel row.
            lo = 0
            n_lanes = TILE
            if c1 - c0 < 8:
                lo = min(c0, TILE - 8)
                n_lanes = 8
            kk = np.int32(k - start)
            wsum = F_ZERO
            for iy in range(r0, r1 + 1):
                dy = np.float32(y0 + iy) + F_HALF - my
                wsum += _composite_lanes(
                    lo, n_lanes, pxc, iy, dy, mx, ca, cb, cc, op, r, gr, bl, z, kk,
                    tp, cr, cg, cb_, cd, lk,
                )  # fmt: skip
            pair_w[k] = wsum
        for iy in range(th):
            for ix in range(tw):
                yy = y0 + iy
                xx = x0 + ix
                color[yy, xx, 0] = cr[iy, ix]
                color[yy, xx, 1] = cg[iy, ix]
                color[yy, xx, 2] = cb_[iy, ix]
                depth[yy, xx] = cd[iy, ix]
                trans[yy, xx] = abs(tp[iy, ix])
                last[yy, xx] = lk[iy, ix]


@njit(parallel=True, cache=True)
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
    # Interleaved strides balance busy and empty image regions across threads.
    n_chunks = 64
    for c in prange(n_chunks):
        _forward_tiles(c, n_chunks, proj, offsets, ids, width, height, color, trans, depth, last,
                       pair_w)  # fmt: skip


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
