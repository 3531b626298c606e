"""Tile binning: which Gaussians touch which 16x16 tile, front to back within each tile.

Instead of sorting (tile, depth) keys for every pair, the visible Gaussians are sorted once by
depth (a stable radix sort of the float32 bit patterns, which order like the values for
positive depths: :mod:`phgs_cli.sorting`), then scattered into per-tile lists in that order:
a counting sort by tile that keeps each tile's list front to back, with depth ties broken by
index.

A Gaussian is listed in a tile only if its ellipse ``sigma <= log(255 o)`` (outside it alpha
< 1/255, so nothing is drawn) reaches a pixel centre of the tile, which is never more than
gsplat's 3.33-sigma rectangle; the rendered image is the same, the lists are shorter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phgs_cli.parallel import for_chunks, for_ranges
from phgs_cli.raster.consts import TILE
from phgs_cli.raster.project import CA, CB, CC, DZ, EX, EY, MX, MY, SMAX, camera_point
from phgs_cli.raster.scratch import empty
from phgs_cli.sorting import argsort_u32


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
def _band_x_range(proj, g, mx, my, smax, ylo, yhi):
    """x range of the ellipse over the rows y in [ylo, yhi]: its extreme-x points lie at
    dy = +-yx and the span ends are concave/convex in y, so the band's extremes are at the
    clamped dy."""
    ca, cb, cc = np.float64(proj[g, CA]), np.float64(proj[g, CB]), np.float64(proj[g, CC])
    cov_xy = -cb / (ca * cc - cb * cb)
    cov_xx = cc / (ca * cc - cb * cb)
    yx = math.sqrt(2.0 * smax / cov_xx) * cov_xy
    y_for_hi = min(max(my + yx, ylo), yhi)
    y_for_lo = min(max(my - yx, ylo), yhi)
    lo = _row_span(mx, my, ca, cb, cc, smax, y_for_lo)[0]
    hi = _row_span(mx, my, ca, cb, cc, smax, y_for_hi)[1]
    return lo, hi


@njit(cache=True, inline="always")
def _tile_cols(proj, g, radii, ty, width, tiles_x):
    """Tile columns [t0, t1) of tile row ``ty`` that Gaussian ``g`` reaches."""
    mx, my = np.float64(proj[g, MX]), np.float64(proj[g, MY])
    smax, ey = np.float64(proj[g, SMAX]), np.float64(proj[g, EY])
    # Pixel-centre rows of this tile row that the ellipse reaches.
    ylo = max(ty * TILE + 0.5, float(math.ceil(my - ey - 0.5)) + 0.5)
    yhi = min(ty * TILE + TILE - 0.5, float(math.floor(my + ey - 0.5)) + 0.5)
    if ylo > yhi:
        return 0, 0
    if ylo <= my - ey + 0.5 and yhi >= my + ey - 0.5:
        # The band holds all of the ellipse's rows (the common case of a small Gaussian):
        # its x range is the bounding box's.
        ex = np.float64(proj[g, EX])
        lo, hi = mx - ex, mx + ex
    else:
        lo, hi = _band_x_range(proj, g, mx, my, smax, ylo, yhi)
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


@njit(cache=True, nogil=True, error_model="numpy")
def _count_pairs(lo, hi, proj, radii, order, width, height, tiles_x, tiles_y, counts, lone):
    """Each Gaussian's tile count, and in ``lone`` its tile where it reaches one alone (-1
    otherwise): most of a dense set's Gaussians lie in one tile, and the fill then writes
    that tile without finding the ellipse's rows and columns again."""
    for k in range(lo, hi):
        g = order[k]
        r0, r1 = _tile_rows(proj, g, radii, height, tiles_y)
        n = 0
        tile = -1
        for ty in range(r0, r1):
            c0, c1 = _tile_cols(proj, g, radii, ty, width, tiles_x)
            if c1 > c0:
                tile = ty * tiles_x + c0
            n += c1 - c0
        counts[k] = n
        lone[k] = tile if n == 1 else -1


@njit(cache=True, nogil=True, error_model="numpy")
def _fill_pairs(
    lo, hi, proj, radii, order, width, height, tiles_x, tiles_y, starts, lone, tile_of, gid_of
):
    for k in range(lo, hi):
        g = order[k]
        j = starts[k]
        if starts[k + 1] == j:
            continue
        if lone[k] >= 0:
            tile_of[j] = lone[k]
            gid_of[j] = g
            continue
        r0, r1 = _tile_rows(proj, g, radii, height, tiles_y)
        for ty in range(r0, r1):
            c0, c1 = _tile_cols(proj, g, radii, ty, width, tiles_x)
            for tx in range(c0, c1):
                tile_of[j] = ty * tiles_x + tx
                gid_of[j] = g
                j += 1


_SCATTER_CHUNKS = 16


def _stable_tile_sort(tile_of, gid_of, n_tiles, scratch=None):
    """Stable counting sort of the pairs by tile, in parallel over contiguous chunks.

    Each chunk counts its pairs per tile; chunk c of tile t then writes after the tile's pairs
    from chunks before c, which keeps the input (depth) order within every tile.
    """
    nc = _SCATTER_CHUNKS
    counts = np.zeros((nc, n_tiles), np.int64)
    for_chunks(_count_tiles, nc, tile_of, counts)
    offsets, base = _tile_bases(counts)
    ids = empty(scratch, "ids", (tile_of.shape[0],), np.int32)
    for_chunks(_scatter_tiles, nc, tile_of, gid_of, base, ids)
    return offsets, ids


@njit(cache=True, nogil=True, error_model="numpy")
def _count_tiles(c, nc, tile_of, counts):
    size = (tile_of.shape[0] + nc - 1) // nc
    for j in range(c * size, min(tile_of.shape[0], (c + 1) * size)):
        counts[c, tile_of[j]] += 1


@njit(cache=True)
def _tile_bases(counts):
    """Tile list offsets [n_tiles + 1] and where each chunk's pairs of each tile start."""
    nc, n_tiles = counts.shape
    offsets = np.zeros(n_tiles + 1, np.int64)
    base = np.empty((nc, n_tiles), np.int64)
    acc = 0
    for t in range(n_tiles):
        offsets[t] = acc
        for c in range(nc):
            base[c, t] = acc
            acc += counts[c, t]
    offsets[n_tiles] = acc
    return offsets, base


@njit(cache=True, nogil=True, error_model="numpy")
def _scatter_tiles(c, nc, tile_of, gid_of, base, ids):
    size = (tile_of.shape[0] + nc - 1) // nc
    cur = base[c].copy()
    for j in range(c * size, min(tile_of.shape[0], (c + 1) * size)):
        t = tile_of[j]
        ids[cur[t]] = gid_of[j]
        cur[t] += 1


@njit(cache=True, nogil=True, error_model="numpy")
def _gather_rows(lo, hi, proj, radii, order, proj_s, radii_s):
    for k in range(lo, hi):
        g = order[k]
        for j in range(proj.shape[1]):
            proj_s[k, j] = proj[g, j]
        radii_s[k, 0] = radii[g, 0]
        radii_s[k, 1] = radii[g, 1]


def depth_order(depths: np.ndarray) -> np.ndarray:
    """Stable argsort (int32) of positive float32 depths [M]: front to back, ties by index.

    A radix sort of the float32 bit patterns, which order like the values for positive
    numbers (:func:`phgs_cli.sorting.argsort_u32`).
    """
    return argsort_u32(np.ascontiguousarray(depths, dtype=np.float32).view(np.uint32))


def depth_candidates(means, view, near, far) -> np.ndarray:
    """[M] int32 the Gaussians between the clipping planes of ``view``, front to back (ties
    by index): a superset of the Gaussians any render at that pose draws, in the order its
    binning puts them (``bin_gaussians``' ``candidates``).

    A depth is the pose's third row applied to a mean, in float64, then rounded to float32,
    as the projection computes it: poses that share that row (the same rotation and depth
    offset, so the views beside a source that move the camera sideways, and any intrinsics)
    share the order, and one sort serves all their renders.

    Args:
        means: [N, 3] float32. view: [4, 4] float64 world-to-camera. near, far: clipping.
    """
    n = means.shape[0]
    z = np.empty(n, np.float32)
    inside = np.empty(n, np.bool_)
    for_ranges(_depth_range, n, means, np.ascontiguousarray(view, np.float64), float(near),
               float(far), z, inside)  # fmt: skip
    cand = np.flatnonzero(inside).astype(np.int32)
    return cand[depth_order(z[cand])]


def depth_key(view) -> bytes:
    """What :func:`depth_candidates` depends on in a pose: its third row."""
    return np.ascontiguousarray(np.asarray(view, np.float64)[2]).tobytes()


@njit(cache=True, nogil=True, error_model="numpy")
def _depth_range(lo, hi, means, view, near, far, z, inside):
    for i in range(lo, hi):
        zc = camera_point(means, i, view)[5]
        inside[i] = zc > near and zc < far
        z[i] = zc


def bin_gaussians(proj, radii, width, height, candidates=None, scratch=None):
    """Per-tile, front-to-back Gaussian lists.

    The visible Gaussians' rows are first gathered into depth order: the binning and the tile
    kernels then read memory nearly in sequence instead of jumping across all N rows.

    Args:
        proj: [N, 16] float32 packed projection (``project.project_forward``).
        radii: [N, 2] int32; 0 marks culled Gaussians.
        candidates: [M] int32 a superset of the visible Gaussians already front to back
            (:func:`depth_order` of their depths); None: sorted here. The fit passes its
            view's order, which moving no mean leaves the same.
        scratch: buffers reused from the binning before
            (:class:`phgs_cli.raster.scratch.Scratch`; its ``proj_s`` and ``ids`` are
            overwritten); None: new arrays.

    Returns:
        ``(order [M] int32, proj_s [M, 16], offsets [n_tiles + 1] int64, ids [pairs] int32)``:
        ``order`` lists the visible Gaussians front to back and ``proj_s = proj[order]``; tile
        ``t`` (row-major) draws rows ``ids[offsets[t]:offsets[t + 1]]`` of ``proj_s``.
    """
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    if candidates is None:
        vis = np.flatnonzero(radii[:, 0] > 0).astype(np.int32)
        order = vis[depth_order(proj[vis, DZ])]
    else:
        # A stable sort of a subset keeps the subset's order in the sorted whole.
        order = candidates[radii[candidates, 0] > 0]
    m = len(order)
    proj_s = empty(scratch, "proj_s", (m, proj.shape[1]), proj.dtype)
    # The arrays below die with this call: new ones, freed before the composite's are made,
    # keep the peak where it is.
    radii_s = np.empty((m, 2), radii.dtype)
    for_ranges(_gather_rows, m, proj, radii, order, proj_s, radii_s)
    seq = np.arange(m, dtype=np.int32)
    # Pairs in depth order (Gaussian-major), filled in parallel ...
    per_g = np.empty(m, np.int64)
    lone = np.empty(m, np.int32)
    for_ranges(_count_pairs, m, proj_s, radii_s, seq, width, height, tiles_x, tiles_y,
               per_g, lone)  # fmt: skip
    starts = np.zeros(m + 1, np.int64)
    np.cumsum(per_g, out=starts[1:])
    tile_of = np.empty(starts[-1], np.int32)
    gid_of = np.empty(starts[-1], np.int32)
    for_ranges(_fill_pairs, m, proj_s, radii_s, seq, width, height, tiles_x, tiles_y,
               starts, lone, tile_of, gid_of)  # fmt: skip
    # ... then a stable sort by tile keeps each tile's list front to back.
    offsets, ids = _stable_tile_sort(tile_of, gid_of, tiles_x * tiles_y, scratch)
    return order, proj_s, offsets, ids
