"""Per-tile backward of the compositing (numba), gsplat's back-to-front re-traversal.

From each pixel's final transmittance and last contributor, Gaussians are revisited from back
to front; the transmittance in front of each is recovered by division (``T /= 1 - alpha``) and
the colour behind it accumulated, which gives d(pixel)/d(alpha) without storing per-pair state.
Gradients are summed per (tile, Gaussian) pair and reduced per Gaussian afterwards, so tiles
run in parallel without atomics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from phgs_cli.raster import _consts as K
from phgs_cli.raster._fastmath import exp_neg
from phgs_cli.raster.forward import F_AMAX, F_AMIN, F_FAR, F_HALF, F_ONE, F_ZERO, tile_rows
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EX, EY, MX, MY, OP

TILE = K.TILE
# Per-pair gradient columns, matching project.project_backward's ``vg``.
N_GRAD = 10


@njit(cache=True, inline="always", fastmath=True)
def _backward_lanes(lo, n_lanes, pxc, iy, dy, mx, ca, cb, cc, op, r, gr, bl, z, kk,
                    tcur, tfin, br, bg, bb, bd, vr, vg, vb, vd, va, lk, acc):  # fmt: skip
    """One Gaussian's back-to-front step over lanes [lo, lo + n_lanes) of one tile row.

    Branch-free like the forward (invalid lanes contribute zeros and leave the state alone);
    adds this row's gradients into ``acc`` [10].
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
    ccdy2 = cc * dy * dy
    for ix in range(np.uint64(lo), np.uint64(lo + n_lanes)):
        dx = pxc[ix] - mx
        sigma = F_HALF * (ca * dx * dx + ccdy2) + cb * dx * dy
        vis = exp_neg(-sigma)
        ov = op * vis
        alpha = min(F_AMAX, ov)
        ok = (lk[iy, ix] >= kk) & (sigma >= F_ZERO) & (alpha >= F_AMIN)
        a_ok = alpha if ok else F_ZERO
        ra = F_ONE / (F_ONE - a_ok)
        t_old = tcur[iy, ix]
        tp = t_old * ra
        fac = a_ok * tp
        pr = vr[iy, ix]
        pg = vg[iy, ix]
        pb = vb[iy, ix]
        pd = vd[iy, ix]
        g_r += fac * pr
        g_g += fac * pg
        g_b += fac * pb
        g_z += fac * pd
        b_r = br[iy, ix]
        b_g = bg[iy, ix]
        b_b = bb[iy, ix]
        b_d = bd[iy, ix]
        v_a = (
            (r * tp - b_r * ra) * pr
            + (gr * tp - b_g * ra) * pg
            + (bl * tp - b_b * ra) * pb
            + (z * tp - b_d * ra) * pd
            + tfin[iy, ix] * ra * va[iy, ix]
        )
        tcur[iy, ix] = tp
        br[iy, ix] = b_r + r * fac
        bg[iy, ix] = b_g + gr * fac
        bb[iy, ix] = b_b + bl * fac
        bd[iy, ix] = b_d + z * fac
        # Past the 0.999 clamp alpha no longer depends on sigma or opacity.
        v_s = -ov * v_a if (ok & (ov <= F_AMAX)) else F_ZERO
        g_ca += F_HALF * v_s * dx * dx
        g_cb += v_s * dx * dy
        g_cc += F_HALF * v_s * dy * dy
        g_mx -= v_s * (ca * dx + cb * dy)
        g_my -= v_s * (cb * dx + cc * dy)
        g_op += vis * v_a if (ok & (ov <= F_AMAX)) else F_ZERO
    acc[0] += g_mx
    acc[1] += g_my
    acc[2] += g_ca
    acc[3] += g_cb
    acc[4] += g_cc
    acc[5] += g_op
    acc[6] += g_r
    acc[7] += g_g
    acc[8] += g_b
    acc[9] += g_z


@njit(cache=True, fastmath=True)
def _backward_tiles(first, step, proj, offsets, ids, width, height, trans, last, v_color,
                    v_alpha, v_depth, pair_grad):  # fmt: skip
    """Back-propagate tiles ``first, first + step, ...`` (a plain function, as the forward's)."""
    tiles_x = (width + TILE - 1) // TILE
    n_tiles = offsets.shape[0] - 1
    n = TILE
    acc = np.zeros(N_GRAD, np.float32)
    pxc = np.empty(TILE, np.float32)
    for t in range(first, n_tiles, step):
        ty = t // tiles_x
        tx = t - ty * tiles_x
        x0 = tx * TILE
        y0 = ty * TILE
        tw = min(TILE, width - x0)
        th = min(TILE, height - y0)
        start = offsets[t]
        if offsets[t + 1] == start:
            continue
        tcur = np.ones((n, n), np.float32)
        tfin = np.ones((n, n), np.float32)
        br = np.zeros((n, n), np.float32)
        bg = np.zeros((n, n), np.float32)
        bb = np.zeros((n, n), np.float32)
        bd = np.zeros((n, n), np.float32)
        vr = np.zeros((n, n), np.float32)
        vg = np.zeros((n, n), np.float32)
        vb = np.zeros((n, n), np.float32)
        vd = np.zeros((n, n), np.float32)
        va = np.zeros((n, n), np.float32)
        lk = np.full((n, n), -1, np.int32)
        for ix in range(TILE):
            pxc[ix] = np.float32(x0 + ix) + F_HALF if ix < tw else F_FAR
        kmax = -1
        for iy in range(th):
            for ix in range(tw):
                yy = y0 + iy
                xx = x0 + ix
                tcur[iy, ix] = trans[yy, xx]
                tfin[iy, ix] = trans[yy, xx]
                vr[iy, ix] = v_color[yy, xx, 0]
                vg[iy, ix] = v_color[yy, xx, 1]
                vb[iy, ix] = v_color[yy, xx, 2]
                vd[iy, ix] = v_depth[yy, xx]
                va[iy, ix] = v_alpha[yy, xx]
                lk[iy, ix] = last[yy, xx]
                kmax = max(kmax, last[yy, xx])
        for kk in range(kmax, -1, -1):
            k = start + kk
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
            lo = 0
            n_lanes = TILE
            if c1 - c0 < 8:
                lo = min(c0, TILE - 8)
                n_lanes = 8
            acc[:] = F_ZERO
            k32 = np.int32(kk)
            for iy in range(r0, r1 + 1):
                dy = np.float32(y0 + iy) + F_HALF - my
                _backward_lanes(
                    lo, n_lanes, pxc, np.uint64(iy), dy, mx, ca, cb, cc, op, r, gr, bl, z, k32,
                    tcur, tfin, br, bg, bb, bd, vr, vg, vb, vd, va, lk, acc,
                )  # fmt: skip
            for j in range(N_GRAD):
                pair_grad[k, j] = acc[j]


@njit(parallel=True, cache=True)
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
    n_chunks = 64
    for c in prange(n_chunks):
        _backward_tiles(c, n_chunks, proj, offsets, ids, width, height, trans, last, v_color,
                        v_alpha, v_depth, pair_grad)  # fmt: skip
