"""Per-tile front-to-back compositing (numba), gsplat's rasterize_to_pixels forward.

Each tile walks its depth-sorted Gaussian list once; for each Gaussian it visits only the
tile rows that its ellipse ``sigma <= log(255 o)`` reaches (outside it alpha < 1/255, so gsplat
would skip those pixels too), evaluating those whole rows as one branch-free vector. The
per-pixel arithmetic, thresholds and order are gsplat's. A tile stops once all of its pixels
have terminated.

A tile's list points at rows scattered over the whole projection table, and a row read where
it is needed stalls on memory before every Gaussian: the lists are walked in batches of
``GATHER`` entries whose rows are first copied into a small buffer, in one loop of independent
loads that the processor overlaps (gsplat stages batches into shared memory the same way).
Between batches the tile also drops the rows above its first and below its last pixel still
running: a stopped pixel takes no update, so the result is the same bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phgs_cli.parallel import for_chunks
from phgs_cli.raster import consts
from phgs_cli.raster.fastmath import exp_neg
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EY, MX, MY, OP, PROJ_COLS

TILE = consts.TILE
# Entries per batch of the list walk; also how often a tile checks whether it is done.
GATHER = 32
F_HALF = np.float32(0.5)
F_ONE = np.float32(1.0)
F_ZERO = np.float32(0.0)
F_AMIN = np.float32(consts.ALPHA_MIN)
F_AMAX = np.float32(consts.ALPHA_MAX)
F_TMIN = np.float32(consts.T_MIN)
F_FAR = np.float32(1e6)


@njit(cache=True, inline="always")
def tile_box(t, tiles_x, width, height):
    """Tile ``t``'s top-left pixel and size: ``x0, y0, tw, th`` (edge tiles are cut)."""
    ty = t // tiles_x
    x0 = (t - ty * tiles_x) * consts.TILE
    y0 = ty * consts.TILE
    return x0, y0, min(consts.TILE, width - x0), min(consts.TILE, height - y0)


@njit(cache=True, inline="always")
def tile_scratch(width, offsets):
    """A tile loop's setup: tiles across, tile count, one thread's pixel-centre x and y
    buffers [TILE * TILE] and its gather buffer [GATHER, 16]."""
    n = TILE * TILE
    return (
        (width + TILE - 1) // TILE, offsets.shape[0] - 1, np.empty(n, np.float32),
        np.empty(n, np.float32), np.empty((GATHER, PROJ_COLS), np.float32),
    )  # fmt: skip


@njit(cache=True, inline="always")
def tile_rows(my, ey, y0, th):
    """Tile-local rows [r0, r1] whose pixel centres the Gaussian's ellipse reaches."""
    r0 = max(0, int(math.ceil(my - ey - 0.5)) - y0)
    r1 = min(th - 1, int(math.floor(my + ey - 0.5)) - y0)
    return r0, r1


@njit(cache=True, inline="always")
def gather_rows(proj, ids, k0, nb, buf):
    """Copy the projection rows of list entries ``k0 .. k0 + nb - 1`` into ``buf`` [GATHER, 16]."""
    for j in range(nb):
        g = ids[k0 + j]
        for c in range(PROJ_COLS):
            buf[j, c] = proj[g, c]


@njit(cache=True, inline="always")
def live_rows(tp):
    """First and last tile row with a pixel still running (``tp > 0``); ``TILE, -1``: none."""
    r0, r1 = consts.TILE, -1
    for r in range(consts.TILE):
        running = False
        for x in range(consts.TILE):
            running |= tp[r * consts.TILE + x] > F_ZERO
        if running:
            r0 = min(r0, r)
            r1 = r
    return r0, r1


@njit(cache=True, inline="always")
def pixel_state(n):
    """A tile's running state over its ``n`` flat pixels, float32 [n] each but the last.

    Returns:
        transmittance (ones), the r, g, b and depth sums (zeros) and the int32
        last-contributor index (-1: none yet).
    """
    return (
        np.ones(n, np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32),
        np.zeros(n, np.float32), np.zeros(n, np.float32), np.full(n, -1, np.int32),
    )  # fmt: skip


@njit(cache=True, inline="always", fastmath=True)
def pixel_alpha(x, y, mx, my, ca, cb, cc, op):
    """gsplat's evaluation of one Gaussian at pixel centre ``x, y`` (float32 throughout).

    Returns:
        ``dx, dy`` (pixel minus mean), ``sigma``, ``vis = exp(-sigma)``, ``ov = op * vis`` and
        the clamped ``alpha``.
    """
    dx = x - mx
    dy = y - my
    sigma = F_HALF * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
    vis = exp_neg(-sigma)
    ov = op * vis
    return dx, dy, sigma, vis, ov, min(F_AMAX, ov)


@njit(cache=True, inline="always", fastmath=True)
def _composite_span(p0, p1, pxc, pyc, mx, my, ca, cb, cc, op, r, gr, bl, z, kk,
                    tp, cr, cg, cb_, cd, lk):  # fmt: skip
    """Composite one Gaussian into the tile's flat pixels [p0, p1) (whole rows); sum(w).

    Branch-free so that LLVM vectorises it: every pixel of the rows is evaluated and the
    gsplat tests (sigma >= 0, alpha >= 1/255, pixel still running, next T > 1e-4) select the
    update. One long loop over whole rows vectorises far better than a short loop per row. A
    pixel that stops stores its transmittance negated, which marks it done. Unsigned indices:
    numba then emits no negative-index wraparound, which would block the vectoriser.
    """
    wsum = F_ZERO
    for p in range(np.uint64(p0), np.uint64(p1)):
        _, _, sigma, _, _, alpha = pixel_alpha(pxc[p], pyc[p], mx, my, ca, cb, cc, op)
        tcur = tp[p]
        nt = tcur * (F_ONE - alpha)
        valid = (tcur > F_ZERO) & (sigma >= F_ZERO) & (alpha >= F_AMIN)
        use = valid & (nt > F_TMIN)
        stop = valid & (nt <= F_TMIN)
        w = alpha * tcur if use else F_ZERO
        cr[p] += w * r
        cg[p] += w * gr
        cb_[p] += w * bl
        cd[p] += w * z
        lv = lk[p]
        tp[p] = nt if use else (-tcur if stop else tcur)
        lk[p] = kk if use else lv
        wsum += w
    return wsum


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _forward_tiles(first, step, proj, offsets, ids, width, height, color, trans, depth, last,
                   pair_w):  # fmt: skip
    """Composite tiles ``first, first + step, ...``.

    The tile loop lives in a plain (non-parallel) function: numba's parfor lowering keeps LLVM
    from vectorising the pixel loop, so the thread pool only hands out tile strides (it calls
    this with the chunk index and the chunk count). A compiled driver passing the stride as a
    literal ran no faster and cost most of a second more to compile.
    """
    tiles_x, n_tiles, pxc, pyc, buf = tile_scratch(width, offsets)
    npx = TILE * TILE
    for t in range(first, n_tiles, step):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        start = offsets[t]
        end = offsets[t + 1]
        tp, cr, cg, cb_, cd, lk = pixel_state(npx)
        # Pixels past the image edge sit far away, so no Gaussian ever reaches them.
        for iy in range(TILE):
            for ix in range(TILE):
                p = iy * TILE + ix
                inside = ix < tw and iy < th
                pxc[p] = np.float32(x0 + ix) + F_HALF if inside else F_FAR
                pyc[p] = np.float32(y0 + iy) + F_HALF if inside else F_FAR
                if not inside:
                    tp[p] = -F_ONE  # counts as done
        lo, hi = 0, TILE - 1
        for k0 in range(start, end, GATHER):
            # Rows still running, checked per batch (cheap); none: the tile is done.
            if k0 > start:
                lo, hi = live_rows(tp)
                if hi < lo:
                    break
            nb = min(GATHER, end - k0)
            gather_rows(proj, ids, k0, nb, buf)
            for j in range(nb):
                my = buf[j, MY]
                r0, r1 = tile_rows(np.float64(my), np.float64(buf[j, EY]), y0, th)
                r0, r1 = max(r0, lo), min(r1, hi)
                if r1 < r0:
                    continue
                pair_w[k0 + j] = _composite_span(
                    r0 * TILE, (r1 + 1) * TILE, pxc, pyc, buf[j, MX], my, buf[j, CA],
                    buf[j, CB], buf[j, CC], buf[j, OP], buf[j, CR], buf[j, CG], buf[j, CBL],
                    buf[j, DZ], np.int32(k0 + j - start), tp, cr, cg, cb_, cd, lk,
                )  # fmt: skip
        for iy in range(th):
            for ix in range(tw):
                p = iy * TILE + ix
                yy = y0 + iy
                xx = x0 + ix
                color[yy, xx, 0] = cr[p]
                color[yy, xx, 1] = cg[p]
                color[yy, xx, 2] = cb_[p]
                depth[yy, xx] = cd[p]
                trans[yy, xx] = abs(tp[p])
                last[yy, xx] = lk[p]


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
    # Interleaved strides of tiles balance busy and empty image regions across threads.
    for_chunks(_forward_tiles, 64, proj, offsets, ids, width, height, color, trans,
               depth, last, pair_w)  # fmt: skip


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


# The compiled kernels, the tile loop first (the cache probe in phgs_cli.warmup); also
# for compile counts in the tests.
KERNELS = (_forward_tiles, reduce_pairs)
