"""Render-based importance scores at one (source) view, for ``phgs compact --score``.

All three render the set with the bundled rasterizer at ``camera`` and return float64 [N]:

- :func:`contribution_score`: the blending-weight sum ``sum_pixels alpha * T`` of each Gaussian.
- :func:`lightgaussian_score`: LightGaussian's global significance restricted to this view,
  ``hits * opacity * (V / V_ref) ** 0.1`` with ``hits`` the pixels the Gaussian is composited
  into and ``V`` the product of its scales, ``V_ref`` chosen as their code does (the volume at
  position ``0.9 N`` of the volumes sorted in descending order).
- :func:`pup_score`: PUP 3D-GS's sensitivity, the log-determinant of the per-Gaussian Fisher
  approximation ``sum_(pixels, channels) g g^T`` over the 6 parameters mean and log-scale, with
  ``g`` the gradient of the rendered pixel value (through the 2D mean and conic; the SH
  view-direction term is left out). From one view the image sees a Gaussian only through its
  5 2D parameters, so this 6x6 matrix has rank <= 5 and its determinant is 0: the score is the
  log pseudo-determinant, the sum of the logs of its 5 largest eigenvalues (PUP sums over many
  views, where the 6th is not 0). Unlike the other two it is a log and can be negative;
  Gaussians that reach no pixel get ``5 log(1e-30)``, the lowest possible value.

Scores of culled Gaussians are 0 (the floor above for ``pup``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phgs_cli.raster import consts
from phgs_cli.raster.backward import N_GRAD
from phgs_cli.raster.consts import DEFAULT_EPS2D
from phgs_cli.raster.forward import reduce_pairs, tile_box, tile_rows
from phgs_cli.raster.numpy_api import Settings, forward_numpy, gaussian_arrays
from phgs_cli.raster.project import CA, CB, CBL, CC, CG, CR, EX, EY, MX, MY, OP, project_backward

TILE = consts.TILE
_PUP_FLOOR = 1e-30


def _forward(gs, camera, eps2d, near, far):
    s = Settings.make(camera, gs.sh_degree, eps2d, near, far)
    return forward_numpy(*gaussian_arrays(gs), s), s


def contribution_score(gs, camera, *, eps2d=DEFAULT_EPS2D, near=0.01, far=1e10) -> np.ndarray:
    """[N] float64 sum over the pixels of ``camera`` of each Gaussian's blending weight."""
    fwd, _ = _forward(gs, camera, eps2d, near, far)
    return fwd["weight_sum"].astype(np.float64)


@njit(cache=True, inline="always")
def _window(proj, g, x0, y0, th):
    """Rows [r0, r1] and columns [c0, c1] (tile-local) of a Gaussian's ellipse in a tile."""
    mx = np.float64(proj[g, MX])
    ex = np.float64(proj[g, EX])
    r0, r1 = tile_rows(np.float64(proj[g, MY]), np.float64(proj[g, EY]), y0, th)
    c0 = max(0, int(math.ceil(mx - ex - 0.5)) - x0)
    c1 = min(TILE - 1, int(math.floor(mx + ex - 0.5)) - x0)
    return r0, r1, c0, c1


@njit(cache=True, inline="always")
def _pair_pixels(proj, g, kk, x0, y0, tw, th, last, pix, ev, record):
    """The pixels that tile pair ``kk`` (Gaussian ``g``) was composited into, row by row.

    Those are the pixels before their last contributor that pass gsplat's sigma and alpha
    tests (the forward composited exactly those). With ``record``, writes their tile-local
    rows and columns into ``pix`` [TILE * TILE, 2] and float32 ``dx, dy, exp(-sigma), alpha``
    into ``ev`` [TILE * TILE, 4]; returns how many there are.
    """
    r0, r1, c0, c1 = _window(proj, g, x0, y0, th)
    ca, cb, cc, op = proj[g, CA], proj[g, CB], proj[g, CC], proj[g, OP]
    n = 0
    for iy in range(r0, r1 + 1):
        dy = np.float32(y0 + iy) + np.float32(0.5) - proj[g, MY]
        for ix in range(c0, min(c1, tw - 1) + 1):
            if last[y0 + iy, x0 + ix] < kk:
                continue
            dx = np.float32(x0 + ix) + np.float32(0.5) - proj[g, MX]
            sigma = np.float32(0.5) * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
            vis = np.exp(-sigma)
            alpha = min(np.float32(consts.ALPHA_MAX), op * vis)
            if sigma >= 0 and alpha >= np.float32(consts.ALPHA_MIN):
                # A constant False lets the compiler drop the stores (hits only counts).
                if record:
                    pix[n, 0] = iy
                    pix[n, 1] = ix
                    ev[n, 0] = dx
                    ev[n, 1] = dy
                    ev[n, 2] = vis
                    ev[n, 3] = alpha
                n += 1
    return n


@njit(cache=True, inline="always")
def _pixel_buffers():
    """Scratch ``pix, ev`` for ``_pair_pixels``, one tile's worth."""
    return np.empty((TILE * TILE, 2), np.int64), np.empty((TILE * TILE, 4), np.float32)


# Scores run once per compaction: the pair kernels stay serial, which keeps their first
# compile short (numba's parallel lowering of these bodies costs seconds).
@njit(cache=True)
def _pair_hits(proj, offsets, ids, width, height, last, out):
    """Pixels each tile pair was composited into (see ``_pair_pixels``)."""
    tiles_x = (width + TILE - 1) // TILE
    pix, ev = _pixel_buffers()
    for t in range(offsets.shape[0] - 1):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        for k in range(offsets[t], offsets[t + 1]):
            out[k] = _pair_pixels(
                proj, ids[k], k - offsets[t], x0, y0, tw, th, last, pix, ev, False
            )


def lightgaussian_score(
    gs, camera, *, v_pow=0.1, eps2d=DEFAULT_EPS2D, near=0.01, far=1e10
) -> np.ndarray:
    """[N] float64 ``hits * opacity * (V / V_ref) ** v_pow`` at this view (see module doc)."""
    fwd, s = _forward(gs, camera, eps2d, near, far)
    hits_pair = np.zeros(fwd["ids"].shape[0], np.float32)
    _pair_hits(fwd["proj"], fwd["offsets"], fwd["ids"], s.width, s.height, fwd["last"], hits_pair)
    hits = np.zeros(len(gs))
    hits[fwd["order"]] = reduce_pairs(fwd["ids"], hits_pair, len(fwd["order"]))[:, 0]
    vol = np.exp(gs.log_scales.astype(np.float64).sum(axis=1))
    ref = np.sort(vol)[::-1][int(len(vol) * 0.9)] if len(vol) else 1.0
    return hits * gs.opacities * np.power(vol / ref, v_pow)


@njit(cache=True)
def _pair_fisher(proj, offsets, ids, width, height, trans, last, out):
    """Per tile pair, ``sum_(pixels, channels) (dI/dalpha * dalpha/dsigma)^2 q q^T`` with
    ``q = dsigma/d(mx, my, conic a, b, c)``, as 15 upper-triangle entries (black background).
    """
    tiles_x = (width + TILE - 1) // TILE
    pix, ev = _pixel_buffers()
    q = np.empty(5)
    for t in range(offsets.shape[0] - 1):
        x0, y0, tw, th = tile_box(t, tiles_x, width, height)
        start = offsets[t]
        if offsets[t + 1] == start:
            continue
        tcur = np.ones((TILE, TILE), np.float64)
        buf = np.zeros((TILE, TILE, 3), np.float64)
        kmax = -1
        for iy in range(th):
            for ix in range(tw):
                tcur[iy, ix] = trans[y0 + iy, x0 + ix]
                kmax = max(kmax, last[y0 + iy, x0 + ix])
        for kk in range(kmax, -1, -1):
            k = start + kk
            g = ids[k]
            ca, cb, cc, op = proj[g, CA], proj[g, CB], proj[g, CC], proj[g, OP]
            col = (proj[g, CR], proj[g, CG], proj[g, CBL])
            for m in range(_pair_pixels(proj, g, kk, x0, y0, tw, th, last, pix, ev, True)):
                iy, ix = pix[m, 0], pix[m, 1]
                dx, dy, vis, alpha = ev[m, 0], ev[m, 1], ev[m, 2], ev[m, 3]
                ra = 1.0 / (1.0 - alpha)
                tp = tcur[iy, ix] * ra
                tcur[iy, ix] = tp
                s2 = 0.0
                for c in range(3):
                    d = col[c] * tp - buf[iy, ix, c] * ra
                    s2 += d * d
                    buf[iy, ix, c] += col[c] * alpha * tp
                if op * vis > consts.ALPHA_MAX:
                    continue
                s2 *= (op * vis) ** 2
                q[0] = -(ca * dx + cb * dy)
                q[1] = -(cb * dx + cc * dy)
                q[2] = 0.5 * dx * dx
                q[3] = dx * dy
                q[4] = 0.5 * dy * dy
                j = 0
                for a in range(5):
                    for b in range(a, 5):
                        out[k, j] += s2 * q[a] * q[b]
                        j += 1


def _param_jacobian(params, fwd, settings) -> np.ndarray:
    """[N, 5, 6] d(mx, my, conic a, b, c)/d(mean, log-scale), exactly: row j is the projection
    backward applied to a unit gradient on quantity j."""
    n = params[0].shape[0]
    jac = np.zeros((n, 5, 6))
    for j in range(5):
        vg = np.zeros((n, N_GRAD), np.float64)
        vg[:, j] = 1.0
        out = [np.zeros(a.shape, np.float64) for a in params]
        project_backward(
            *params, settings.degree, settings.view, settings.campos, settings.intr,
            settings.eps2d, fwd["radii"], vg, *out,
        )  # fmt: skip
        jac[:, j, :3] = out[0]
        jac[:, j, 3:] = out[2]
    return jac


def pup_score(gs, camera, *, eps2d=DEFAULT_EPS2D, near=0.01, far=1e10) -> np.ndarray:
    """[N] float64 log pseudo-determinant of the Fisher over mean and log-scale (module doc)."""
    fwd, s = _forward(gs, camera, eps2d, near, far)
    pair = np.zeros((fwd["ids"].shape[0], 15), np.float64)
    _pair_fisher(
        fwd["proj"], fwd["offsets"], fwd["ids"], s.width, s.height, fwd["trans"], fwd["last"],
        pair,
    )  # fmt: skip
    upper = np.zeros((len(gs), 15))
    upper[fwd["order"]] = reduce_pairs(fwd["ids"], pair, len(fwd["order"]))
    m5 = np.zeros((len(gs), 5, 5))
    iu = np.triu_indices(5)
    m5[:, iu[0], iu[1]] = upper
    m5[:, iu[1], iu[0]] = upper
    visible = fwd["radii"][:, 0] > 0
    score = np.full(len(gs), 5 * math.log(_PUP_FLOOR))
    if visible.any():
        jac = _param_jacobian(gaussian_arrays(gs), fwd, s)[visible]
        fisher = np.matmul(np.matmul(jac.transpose(0, 2, 1), m5[visible]), jac)
        top5 = np.linalg.eigvalsh(fisher)[:, 1:]  # ascending: drop the (near-)zero one
        score[visible] = np.log(np.maximum(top5, _PUP_FLOOR)).sum(axis=1)
    return score
