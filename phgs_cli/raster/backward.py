"""Per-tile backward of the compositing (numba), gsplat's back-to-front re-traversal.

From each pixel's final transmittance and last contributor, Gaussians are revisited from back
to front; the transmittance in front of each is recovered by division (``T /= 1 - alpha``) and
the colour behind it accumulated, which gives d(pixel)/d(alpha) without storing per-pair state.
Gradients are summed per (tile, Gaussian) pair and reduced per Gaussian afterwards, so tiles
run in parallel without atomics.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from phgs_cli.raster import _consts as K
from phgs_cli.raster.forward import (
    F_AMAX,
    F_AMIN,
    F_HALF,
    F_ONE,
    F_ZERO,
    row_cols,
    tile_rows,
)
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, DZ, EY, MX, MY, OP, SMAX

TILE = K.TILE
# Per-pair gradient columns, matching project.project_backward's ``vg``.
N_GRAD = 10


@njit(parallel=True, cache=True, fastmath=True)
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
        if offsets[t + 1] == start:
            continue
        n = TILE * TILE
        tcur = np.ones(n, np.float32)
        tfin = np.ones(n, np.float32)
        br = np.zeros(n, np.float32)
        bg = np.zeros(n, np.float32)
        bb = np.zeros(n, np.float32)
        bd = np.zeros(n, np.float32)
        vr = np.zeros(n, np.float32)
        vg = np.zeros(n, np.float32)
        vb = np.zeros(n, np.float32)
        vd = np.zeros(n, np.float32)
        va = np.zeros(n, np.float32)
        lk = np.full(n, -1, np.int32)
        kmax = -1
        for iy in range(th):
            for ix in range(tw):
                p = iy * TILE + ix
                yy = y0 + iy
                xx = x0 + ix
                tcur[p] = trans[yy, xx]
                tfin[p] = trans[yy, xx]
                vr[p] = v_color[yy, xx, 0]
                vg[p] = v_color[yy, xx, 1]
                vb[p] = v_color[yy, xx, 2]
                vd[p] = v_depth[yy, xx]
                va[p] = v_alpha[yy, xx]
                lk[p] = last[yy, xx]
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
            smax = np.float64(proj[g, SMAX])
            r0, r1 = tile_rows(np.float64(my), np.float64(proj[g, EY]), y0, th)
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
            for iy in range(r0, r1 + 1):
                c0, c1 = row_cols(
                    np.float64(mx), np.float64(my), np.float64(ca), np.float64(cb),
                    np.float64(cc), smax, y0 + iy + 0.5, x0, tw,
                )  # fmt: skip
                dy = np.float32(y0 + iy) + F_HALF - my
                base = iy * TILE
                for ix in range(c0, c1 + 1):
                    p = base + ix
                    if lk[p] < kk:
                        continue
                    dx = np.float32(x0 + ix) + F_HALF - mx
                    sigma = F_HALF * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if sigma < F_ZERO:
                        continue
                    vis = np.exp(-sigma)
                    ov = op * vis
                    alpha = min(F_AMAX, ov)
                    if alpha < F_AMIN:
                        continue
                    ra = F_ONE / (F_ONE - alpha)
                    tp = tcur[p] * ra
                    tcur[p] = tp
                    fac = alpha * tp
                    g_r += fac * vr[p]
                    g_g += fac * vg[p]
                    g_b += fac * vb[p]
                    g_z += fac * vd[p]
                    v_a = (
                        (r * tp - br[p] * ra) * vr[p]
                        + (gr * tp - bg[p] * ra) * vg[p]
                        + (bl * tp - bb[p] * ra) * vb[p]
                        + (z * tp - bd[p] * ra) * vd[p]
                        + tfin[p] * ra * va[p]
                    )
                    br[p] += r * fac
                    bg[p] += gr * fac
                    bb[p] += bl * fac
                    bd[p] += z * fac
                    if ov <= F_AMAX:
                        v_s = -ov * v_a
                        g_ca += F_HALF * v_s * dx * dx
                        g_cb += v_s * dx * dy
                        g_cc += F_HALF * v_s * dy * dy
                        g_mx -= v_s * (ca * dx + cb * dy)
                        g_my -= v_s * (cb * dx + cc * dy)
                        g_op += vis * v_a
            pg = pair_grad[k]
            pg[0] = g_mx
            pg[1] = g_my
            pg[2] = g_ca
            pg[3] = g_cb
            pg[4] = g_cc
            pg[5] = g_op
            pg[6] = g_r
            pg[7] = g_g
            pg[8] = g_b
            pg[9] = g_z
