"""Tile binning: which Gaussians touch which 16x16 tile, front to back within each tile.

Instead of sorting (tile, depth) keys for every pair, the visible Gaussians are sorted once by
depth (a stable two-pass radix sort of the float32 bit patterns, which order like the values
for positive depths), then scattered into per-tile lists in that order: a counting sort by tile
that keeps each tile's list front to back, with depth ties broken by index.

A Gaussian is listed in a tile only if its ellipse ``sigma <= log(255 o)`` (outside it alpha
< 1/255, so nothing is drawn) reaches a pixel centre of the tile, which is never more than
gsplat's 3.33-sigma rectangle; the rendered image is the same, the lists are shorter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from phgs_cli.raster._consts import TILE
from phgs_cli.raster.project import CA, CB, CC, EY, MX, MY, SMAX


@njit(cache=True)
def _radix_argsort_f32(keys):
    """Stable argsort of non-negative float32 ``keys`` [M] (two 16-bit LSD passes)."""
    m = keys.shape[0]
    bits = keys.view(np.uint32)
    idx = np.arange(m).astype(np.int32)
    tmp = np.empty(m, np.int32)
    for shift in (0, 16):
        count = np.zeros(65537, np.int64)
        for i in range(m):
            count[((bits[idx[i]] >> shift) & 0xFFFF) + 1] += 1
        for d in range(65536):
            count[d + 1] += count[d]
        for i in range(m):
            j = idx[i]
            d = (bits[j] >> shift) & 0xFFFF
            tmp[count[d]] = j
            count[d] += 1
        idx, tmp = tmp, idx
    return idx


@njit(cache=True, inline="always")
def _row_span(mx, my, ca, cb, cc, smax, yc):
    """Continuous x interval where the ellipse ``sigma <= smax`` crosses the line y = yc.

    Callers pass lines inside the ellipse's y range; rounding at its top and bottom can make
    the discriminant slightly negative, which is read as the tangent point.
    """
    dy = yc - my
    qb = cb * dy
    disc = qb * qb - ca * (cc * dy * dy - 2.0 * smax)
    sq = math.sqrt(max(disc, 0.0))
    return mx + (-qb - sq) / ca, mx + (-qb + sq) / ca


@njit(cache=True, inline="always")
def _tile_cols(proj, g, radii, ty, width, tiles_x):
    """Tile columns [t0, t1) of tile row ``ty`` that Gaussian ``g`` reaches."""
    mx, my = np.float64(proj[g, MX]), np.float64(proj[g, MY])
    ca, cb, cc = np.float64(proj[g, CA]), np.float64(proj[g, CB]), np.float64(proj[g, CC])
    smax, ey = np.float64(proj[g, SMAX]), np.float64(proj[g, EY])
    # Pixel-centre rows of this tile row that the ellipse reaches.
    ylo = max(ty * TILE + 0.5, float(math.ceil(my - ey - 0.5)) + 0.5)
    yhi = min(ty * TILE + TILE - 0.5, float(math.floor(my + ey - 0.5)) + 0.5)
    if ylo > yhi:
        return 0, 0
    # The ellipse's x range over the band: its extreme-x points lie at dy = +-yx, and the
    # span ends are concave/convex in y, so the band's extreme is at the clamped dy.
    cov_xy = -cb / (ca * cc - cb * cb)
    cov_xx = cc / (ca * cc - cb * cb)
    yx = math.sqrt(2.0 * smax / cov_xx) * cov_xy
    y_for_hi = min(max(my + yx, ylo), yhi)
    y_for_lo = min(max(my - yx, ylo), yhi)
    lo = _row_span(mx, my, ca, cb, cc, smax, y_for_lo)[0]
    hi = _row_span(mx, my, ca, cb, cc, smax, y_for_hi)[1]
    # Columns whose pixel centre lies in [lo, hi], also bounded by gsplat's radius rectangle.
    j0 = max(float(math.ceil(lo - 0.5 - 1e-3)), float(math.floor(mx - radii[g, 0])), 0.0)
    j1 = min(float(math.floor(hi - 0.5 + 1e-3)), math.ceil(mx + radii[g, 0]) - 1.0, width - 1.0)
    if j0 > j1:
        return 0, 0
    return int(j0) // TILE, min(int(j1) // TILE + 1, tiles_x)


@njit(cache=True, inline="always")
def _tile_rows(proj, g, radii, height, tiles_y):
    my, ey = np.float64(proj[g, MY]), np.float64(proj[g, EY])
    i0 = max(float(math.ceil(my - ey - 0.5)), float(math.floor(my - radii[g, 1])), 0.0)
    i1 = min(float(math.floor(my + ey - 0.5)), math.ceil(my + radii[g, 1]) - 1.0, height - 1.0)
    if i0 > i1:
        return 0, 0
    return int(i0) // TILE, min(int(i1) // TILE + 1, tiles_y)


@njit(parallel=True, cache=True)
def _count_pairs(proj, radii, order, width, height, tiles_x, tiles_y, counts):
    for k in prange(order.shape[0]):
        g = order[k]
        r0, r1 = _tile_rows(proj, g, radii, height, tiles_y)
        n = 0
        for ty in range(r0, r1):
            c0, c1 = _tile_cols(proj, g, radii, ty, width, tiles_x)
            n += c1 - c0
        counts[k] = n


@njit(parallel=True, cache=True)
def _fill_pairs(proj, radii, order, width, height, tiles_x, tiles_y, starts, tile_of_pair):
    for k in prange(order.shape[0]):
        g = order[k]
        j = starts[k]
        r0, r1 = _tile_rows(proj, g, radii, height, tiles_y)
        for ty in range(r0, r1):
            c0, c1 = _tile_cols(proj, g, radii, ty, width, tiles_x)
            for tx in range(c0, c1):
                tile_of_pair[j] = ty * tiles_x + tx
                j += 1


@njit(cache=True)
def bin_gaussians(proj, radii, width, height):
    """Per-tile, front-to-back Gaussian lists.

    Args:
        proj: [N, 16] float32 packed projection (``project.project_forward``).
        radii: [N, 2] int32; 0 marks culled Gaussians.

    Returns:
        ``(offsets [n_tiles + 1] int64, ids [pairs] int32)``: tile ``t`` (row-major) draws
        ``ids[offsets[t]:offsets[t + 1]]`` in that order.
    """
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    n_tiles = tiles_x * tiles_y
    n = radii.shape[0]
    nvis = 0
    for i in range(n):
        if radii[i, 0] > 0:
            nvis += 1
    vis = np.empty(nvis, np.int32)
    depth = np.empty(nvis, np.float32)
    j = 0
    for i in range(n):
        if radii[i, 0] > 0:
            vis[j] = i
            depth[j] = proj[i, 9]
            j += 1
    order = vis[_radix_argsort_f32(depth)]

    # Pairs in depth order (Gaussian-major), filled in parallel ...
    per_g = np.empty(nvis, np.int64)
    _count_pairs(proj, radii, order, width, height, tiles_x, tiles_y, per_g)
    starts = np.empty(nvis + 1, np.int64)
    starts[0] = 0
    for k in range(nvis):
        starts[k + 1] = starts[k] + per_g[k]
    n_pairs = starts[nvis]
    tile_of_pair = np.empty(n_pairs, np.int32)
    _fill_pairs(proj, radii, order, width, height, tiles_x, tiles_y, starts, tile_of_pair)
    # ... then a stable counting sort by tile keeps each tile's list front to back.
    offsets = np.zeros(n_tiles + 1, np.int64)
    for j in range(n_pairs):
        offsets[tile_of_pair[j] + 1] += 1
    for t in range(n_tiles):
        offsets[t + 1] += offsets[t]
    cursor = offsets[:n_tiles].copy()
    ids = np.empty(n_pairs, np.int32)
    for k in range(nvis):
        g = order[k]
        for j in range(starts[k], starts[k + 1]):
            t = tile_of_pair[j]
            ids[cursor[t]] = g
            cursor[t] += 1
    return offsets, ids
