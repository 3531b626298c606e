"""Per-tile backward of the compositing (numba), gsplat's back-to-front re-traversal.

From each pixel's final transmittance and last contributor, Gaussians are revisited from back
to front; the transmittance in front of each is recovered by division (``T /= 1 - alpha``) and
the colour behind it accumulated, which gives d(pixel)/d(alpha) without storing per-pair state.
Gradients are summed per (tile, Gaussian) pair and reduced per Gaussian afterwards, so tiles
run in parallel without atomics. The lists are walked in the forward's batches, each batch's
projection rows copied into a small buffer first, and only over the rows that hold a pixel
whose last contributor is at or past the batch (the others take no update).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_chunks
from phgs_cli.raster import consts
from phgs_cli.raster.forward import (
    F_AMAX,
    F_AMIN,
    F_FAR,
    F_HALF,
    F_ONE,
    F_ZERO,
    GATHER,
    gather_rows,
    pixel_alpha,
    pixel_state,
    tile_box,
    tile_rows,
    tile_scratch,
)
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EY, MX, MY, OP

TILE = consts.TILE
# Per-pair gradient columns, matching project.project_backward's ``vg``.
N_GRAD = 10
# Per-pair gradient columns of the colour-only backward: conic a, b, c, opacity, r, g, b
# (``N_GRAD``'s columns 2-8), what a fit that moves no mean and matches colour alone reads.
N_COLOUR_GRAD = 7


@njit(cache=True, inline="always", fastmath=True)
def _backward_span(p0, p1, pxc, pyc, mx, my, ca, cb, cc, op, r, gr, bl, z, kk,
                   tcur, tfin, br, bg, bb, bd, vr, vg, vb, vd, va, lk, acc, full):  # fmt: skip
    """One Gaussian's back-to-front step over the tile's flat pixels [p0, p1) (whole rows).

    Branch-free like the forward (invalid pixels contribute zeros and leave the state alone);
    adds the gradients into ``acc``: ``N_GRAD`` of them, or with ``full`` False (a constant
    where it is inlined, so the terms fall away) the ``N_COLOUR_GRAD`` of the colour image's
    gradient alone, without the mean, depth and alpha terms.
    """
    g_mx = F_ZERO
    g_my = F_ZERO
    g_ca = F_ZERO
    g_cb = F_ZERO
    g_cc = F_ZERO
    g_op = F_ZERO
    g_r = F_ZERO
    g_g = F_ZERO
    g_b = F_ZERO
    g_z = F_ZERO
    for p in range(np.uint64(p0), np.uint64(p1)):
        dx, dy, sigma, vis, ov, alpha = pixel_alpha(pxc[p], pyc[p], mx, my, ca, cb, cc, op)
        ok = (lk[p] >= kk) & (sigma >= F_ZERO) & (alpha >= F_AMIN)
        a_ok = alpha if ok else F_ZERO
        ra = F_ONE / (F_ONE - a_ok)
        tp = tcur[p] * ra
        fac = a_ok * tp
        pr = vr[p]
        pg = vg[p]
        pb = vb[p]
        g_r += fac * pr
        g_g += fac * pg
        g_b += fac * pb
        b_r = br[p]
        b_g = bg[p]
        b_b = bb[p]
        v_a = (r * tp - b_r * ra) * pr + (gr * tp - b_g * ra) * pg + (bl * tp - b_b * ra) * pb
        if full:
            pd = vd[p]
            g_z += fac * pd
            b_d = bd[p]
            v_a += (z * tp - b_d * ra) * pd + tfin[p] * ra * va[p]
            bd[p] = b_d + z * fac
        tcur[p] = tp
        br[p] = b_r + r * fac
        bg[p] = b_g + gr * fac
        bb[p] = b_b + bl * fac
        # Past the 0.999 clamp alpha no longer depends on sigma or opacity.
        live = ok & (ov <= F_AMAX)
        v_s = -ov * v_a if live else F_ZERO
        g_ca += F_HALF * v_s * dx * dx
        g_cb += v_s * dx * dy
        g_cc += F_HALF * v_s * dy * dy
        if full:
            g_mx -= v_s * (ca * dx + cb * dy)
            g_my -= v_s * (cb * dx + cc * dy)
        g_op += vis * v_a if live else F_ZERO
    c = 0
    if full:
        acc[0] = g_mx
        acc[1] = g_my
        c = 2
    acc[c] = g_ca
    acc[c + 1] = g_cb
    acc[c + 2] = g_cc
    acc[c + 3] = g_op
    acc[c + 4] = g_r
    acc[c + 5] = g_g
    acc[c + 6] = g_b
    if full:
        acc[9] = g_z


@njit(cache=True, inline="always", fastmath=True)
def _tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color, v_alpha,
           v_depth, pair_grad, full):  # fmt: skip
    """Back-propagate tiles ``first, first + step, ...`` (``full``: as :func:`_backward_span`;
    ``v_alpha`` and ``v_depth`` are not read without it)."""
    tiles_x, n_tiles, pxc, pyc, buf = tile_scratch(width, offsets)
    n = TILE * TILE
    cols = pair_grad.shape[1]
    acc = np.zeros(cols, np.float32)
    for t in range(first, n_tiles, step):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        start = offsets[t]
        if offsets[t + 1] == start:
            continue
        # br, bg, bb, bd: the colour and depth composited behind the current Gaussian.
        tcur, br, bg, bb, bd, lk = pixel_state(n)
        tfin = np.ones(n, np.float32)
        vr = np.zeros(n, np.float32)
        vg = np.zeros(n, np.float32)
        vb = np.zeros(n, np.float32)
        vd = np.zeros(n, np.float32)
        va = np.zeros(n, np.float32)
        # Each row's latest last contributor: rows whose pixels all end before a batch skip it.
        row_last = np.full(TILE, -1, np.int32)
        for iy in range(TILE):
            for ix in range(TILE):
                p = iy * TILE + ix
                if ix < tw and iy < th:
                    yy = y0 + iy
                    xx = x0 + ix
                    pxc[p] = np.float32(xx) + F_HALF
                    pyc[p] = np.float32(yy) + F_HALF
                    tcur[p] = trans[yy, xx]
                    vr[p] = v_color[yy, xx, 0]
                    vg[p] = v_color[yy, xx, 1]
                    vb[p] = v_color[yy, xx, 2]
                    if full:
                        tfin[p] = trans[yy, xx]
                        vd[p] = v_depth[yy, xx]
                        va[p] = v_alpha[yy, xx]
                    lk[p] = last[yy, xx]
                    row_last[iy] = max(row_last[iy], last[yy, xx])
                else:
                    pxc[p] = F_FAR  # never reached; lk = -1 keeps them out as well
                    pyc[p] = F_FAR
        kmax = -1  # a loop, not row_last.max(): np.max is one more implementation to compile
        for r in range(TILE):
            kmax = max(kmax, row_last[r])
        # Batches from the back: entries [b0, b0 + nb) of the list, walked last to first.
        for top in range(kmax + 1, 0, -GATHER):
            b0 = max(0, top - GATHER)
            nb = top - b0
            lo, hi = TILE, -1
            for r in range(TILE):
                if row_last[r] >= b0:
                    lo = min(lo, r)
                    hi = r
            gather_rows(proj, ids, start + b0, nb, buf)
            for j in range(nb - 1, -1, -1):
                kk = b0 + j
                my = buf[j, MY]
                r0, r1 = tile_rows(np.float64(my), np.float64(buf[j, EY]), y0, th)
                r0, r1 = max(r0, lo), min(r1, hi)
                if r1 < r0:
                    continue
                _backward_span(
                    r0 * TILE, (r1 + 1) * TILE, pxc, pyc, buf[j, MX], my, buf[j, CA],
                    buf[j, CB], buf[j, CC], buf[j, OP], buf[j, CR], buf[j, CG], buf[j, CBL],
                    buf[j, DZ], np.int32(kk), tcur, tfin, br, bg, bb, bd, vr, vg, vb, vd, va,
                    lk, acc, full,
                )  # fmt: skip
                for c in range(cols):
                    pair_grad[start + kk, c] = acc[c]


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _backward_tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color,
                    v_alpha, v_depth, pair_grad):  # fmt: skip
    """Back-propagate tiles ``first, first + step, ...`` (a plain function, as the forward's)."""
    _tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color, v_alpha,
           v_depth, pair_grad, True)  # fmt: skip


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _colour_tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color,
                  pair_grad):  # fmt: skip
    """:func:`_backward_tiles` with the colour image's gradient alone."""
    _tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color, trans, trans,
           pair_grad, False)  # fmt: skip


@njit(cache=True, inline="always")
def _reduce(ids, order, pair_grad, out, cols):
    for k in range(ids.shape[0]):
        g = order[ids[k]]
        for c in range(cols):
            out[g, c] += pair_grad[k, c]


@njit(cache=True)
def reduce_gradients(ids, order, pair_grad, out):
    """Add each tile pair's [pairs, N_GRAD] gradients into ``out`` [N, N_GRAD] (float64) at
    its Gaussian's row in the input (``order[ids[k]]``): the per-Gaussian reduction and the
    scatter back to input order in one pass, the column loop a compile-time constant."""
    _reduce(ids, order, pair_grad, out, N_GRAD)


@njit(cache=True)
def reduce_colour_gradients(ids, order, pair_grad, out):
    """:func:`reduce_gradients` of the colour-only backward's ``N_COLOUR_GRAD`` columns."""
    _reduce(ids, order, pair_grad, out, N_COLOUR_GRAD)


def raster_backward(
    proj, offsets, ids, width, height, trans, last, v_color, v_alpha, v_depth, pair_grad
):
    """Gradients of the premultiplied colour, alpha (= 1 - T) and sum(w z) images.

    Args:
        trans, last: the forward's final transmittance and last-contributor images.
        v_color [H, W, 3], v_alpha [H, W], v_depth [H, W]: float32 upstream gradients.
        pair_grad: [pairs, 10] float32 out (zero-filled): d/d(mx, my, conic a, b, c, opacity,
            r, g, b, depth) of each tile pair.
    """
    for_chunks(_backward_tiles, 64, proj, offsets, ids, width, height, trans, last, v_color,
               v_alpha, v_depth, pair_grad)  # fmt: skip


def colour_backward(proj, offsets, ids, width, height, trans, last, v_color, pair_grad):
    """:func:`raster_backward` where only the colour image has a gradient (the fit's loss).

    Args:
        pair_grad: [pairs, N_COLOUR_GRAD] float32 out (zero-filled): d/d(conic a, b, c,
            opacity, r, g, b) of each tile pair.
    """
    for_chunks(_colour_tiles, 64, proj, offsets, ids, width, height, trans, last, v_color,
               pair_grad)  # fmt: skip


# The compiled kernels, the fit's tile loop first (the cache probe in phgs_cli.warmup); also
# for compile counts in the tests.
KERNELS = (_colour_tiles, reduce_colour_gradients, _backward_tiles, reduce_gradients)
