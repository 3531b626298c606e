"""The fit's projection: means, rotations and SH beyond DC held fixed, per view.

The fit changes colour DC, opacity and scales only. At a given camera everything else the
projection computes is then fixed: the mean's pixel position and depth, the depth order, the
clipped Jacobian times the view and rotation matrices (``T = J V R``, so the screen
covariance is ``T diag(s^2) T^T + eps2d I``) and the view-dependent SH terms. :func:`prepare`
computes them once per view; :func:`project` and :func:`project_backward` then cost a few
products per Gaussian instead of the rotation, the 3x3 sandwich and the SH basis, and the
binning walks the view's depth order instead of sorting again. The tile lists themselves
are kept across steps (:class:`ViewBins`): made for Gaussians a little larger and more opaque
than they are, they hold while the fit's steps stay within that room, and a step through them
only projects and gathers rows (:func:`project_binned`).

The packed rows and radii are those of :func:`phgs_cli.raster.project.project_forward` up to
rounding (``T`` is stored in float32); the tests compare both, outputs and gradients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges
from phgs_cli.raster import consts
from phgs_cli.raster.project import (
    EY,
    PROJ_COLS,
    camera_point,
    clip_limits,
    cov_gradient,
    opacity_of,
    pack_row,
    rotmat,
)
from phgs_cli.raster.sh import sh_basis

ALPHA_MIN = consts.ALPHA_MIN
EXTEND = consts.EXTEND
SH_C0 = consts.SH_C0
# Columns of the per-view geometry table: pixel position, depth, T (2 x 3, row-major) and the
# colour without its DC term.
GX, GY, GZ, T00, T01, T02, T10, T11, T12, RR, RG, RB = range(12)
GEOM_COLS = 12


@dataclass
class FixedView:
    """What stays fixed at one camera while colour DC, opacity and scales are fitted.

    Attributes:
        geom: [N, 12] float32 rows (module constants ``GX .. RB``).
        inside: [N] uint8, 1 where the mean lies between the clipping planes.
        order: [M] int32 the Gaussians inside, front to back (ties by index).
        intr: [6] float64 ``fx, fy, cx, cy, width, height``.
        eps2d: rasterizer dilation.
    """

    geom: np.ndarray
    inside: np.ndarray
    order: np.ndarray
    intr: np.ndarray
    eps2d: float


def prepare(means, quats, sh, degree, view, campos, intr, eps2d, near, far,
            order=None, into: FixedView | None = None) -> FixedView:  # fmt: skip
    """The fixed part of the projection of N Gaussians at one camera.

    Args:
        means, quats, sh: float32 [N, 3], [N, 4], [N, K, 3].
        degree: SH degree evaluated (0..3).
        view: [4, 4] float64 world-to-camera; campos: [3] float64 camera centre.
        intr: [6] float64 ``fx, fy, cx, cy, width, height``.
        order: ``tiles.depth_candidates(means, view, near, far)`` where another view shares
            it; None: sorted here.
        into: an earlier view's part of the same N Gaussians, whose tables this one takes
            over (that view's part is then no longer valid); None: new tables.
    """
    from phgs_cli.raster.tiles import depth_order

    n = means.shape[0]
    if into is not None and into.geom.shape[0] == n:
        geom, inside = into.geom, into.inside
    else:
        geom = np.empty((n, GEOM_COLS), np.float32)
        inside = np.empty(n, np.uint8)
    for_ranges(
        _prepare_range, n, means, quats, sh, int(degree), view, campos, intr,
        float(near), float(far), geom, inside,
    )  # fmt: skip
    if order is None:
        cand = np.flatnonzero(inside).astype(np.int32)
        order = cand[depth_order(np.ascontiguousarray(geom[cand, GZ]))]
    return FixedView(geom, inside, order, np.asarray(intr, np.float64), float(eps2d))


@njit(cache=True, nogil=True, error_model="numpy")
def _prepare_range(lo, hi, means, quats, sh, degree, view, campos, intr, near, far, geom,
                   inside):  # fmt: skip
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    lxn, lxp, lyn, lyp = clip_limits(intr)
    nb = (degree + 1) * (degree + 1)
    for i in range(lo, hi):
        px, py, pz, xc, yc, zc = camera_point(means, i, view)
        inside[i] = 0
        if not (zc > near and zc < far):
            continue
        inside[i] = 1
        rz = 1.0 / zc
        u = min(max(xc * rz, -lxn), lxp)
        v = min(max(yc * rz, -lyn), lyp)
        j00, j02 = fx * rz, -fx * u * rz
        j11, j12 = fy * rz, -fy * v * rz
        rm = rotmat(quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3])
        row = geom[i]
        for k in range(3):
            # Column k of V R: the camera-frame direction of the Gaussian's axis k.
            a0 = view[0, 0] * rm[k] + view[0, 1] * rm[3 + k] + view[0, 2] * rm[6 + k]
            a1 = view[1, 0] * rm[k] + view[1, 1] * rm[3 + k] + view[1, 2] * rm[6 + k]
            a2 = view[2, 0] * rm[k] + view[2, 1] * rm[3 + k] + view[2, 2] * rm[6 + k]
            row[T00 + k] = j00 * a0 + j02 * a2
            row[T10 + k] = j11 * a1 + j12 * a2
        row[GX] = fx * xc * rz + cx
        row[GY] = fy * yc * rz + cy
        row[GZ] = zc
        dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
        dn = 1.0 / max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
        bs = sh_basis(dx * dn, dy * dn, dz * dn)
        r, g, bl = 0.5, 0.5, 0.5
        for k in range(1, nb):
            r += bs[k] * sh[i, k, 0]
            g += bs[k] * sh[i, k, 1]
            bl += bs[k] * sh[i, k, 2]
        row[RR] = r
        row[RG] = g
        row[RB] = bl


def project(fv: FixedView, log_scales, logits, sh_dc, proj, radii) -> None:
    """Fill ``proj`` [N, 16] and ``radii`` [N, 2] as ``project_forward`` would.

    Args:
        fv: the view's fixed part (:func:`prepare`).
        log_scales: [N, 3] float32; logits: [N] float32; sh_dc: [N, 3] float32 (any strides).
    """
    for_ranges(
        _project_range, log_scales.shape[0], fv.geom, fv.inside, log_scales, logits, sh_dc,
        fv.intr, fv.eps2d, proj, radii,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _screen_cov(row, s0, s1, s2, eps2d):
    """``T diag(s^2) T^T + eps2d I``: its ``a, b, c``."""
    v0, v1, v2 = s0 * s0, s1 * s1, s2 * s2
    t00, t01, t02 = np.float64(row[T00]), np.float64(row[T01]), np.float64(row[T02])
    t10, t11, t12 = np.float64(row[T10]), np.float64(row[T11]), np.float64(row[T12])
    a = t00 * t00 * v0 + t01 * t01 * v1 + t02 * t02 * v2 + eps2d
    b = t00 * t10 * v0 + t01 * t11 * v1 + t02 * t12 * v2
    c = t10 * t10 * v0 + t11 * t11 * v1 + t12 * t12 * v2 + eps2d
    return a, b, c


@njit(cache=True, nogil=True, error_model="numpy")
def _project_range(lo, hi, geom, inside, log_scales, logits, sh_dc, intr, eps2d, proj, radii):
    w, h = intr[4], intr[5]
    for i in range(lo, hi):
        radii[i, 0] = 0
        radii[i, 1] = 0
        if inside[i] == 0:
            continue
        op = opacity_of(logits[i])
        if op < ALPHA_MIN:
            continue
        g = geom[i]
        s0 = math.exp(log_scales[i, 0])
        s1 = math.exp(log_scales[i, 1])
        s2 = math.exp(log_scales[i, 2])
        a, b, c = _screen_cov(g, s0, s1, s2, eps2d)
        det = a * c - b * b
        if not det > 0.0:
            continue
        rx = math.ceil(EXTEND * math.sqrt(a))
        ry = math.ceil(EXTEND * math.sqrt(c))
        mx, my = np.float64(g[GX]), np.float64(g[GY])
        if not (mx + rx > 0 and mx - rx < w and my + ry > 0 and my - ry < h):
            continue
        r = g[RR] + SH_C0 * sh_dc[i, 0]
        gr = g[RG] + SH_C0 * sh_dc[i, 1]
        bl = g[RB] + SH_C0 * sh_dc[i, 2]
        pack_row(proj[i], mx, my, a, b, c, det, op, r, gr, bl, g[GZ])
        radii[i, 0] = np.int32(rx)
        radii[i, 1] = np.int32(ry)


@dataclass
class ViewBins:
    """Tile lists made for a view's Gaussians grown past their extents, kept over steps.

    Made at screen covariances ``BIN_COV_GROWTH`` times and opacity logits
    ``BIN_LOGIT_GROWTH`` above the set's, the lists hold every tile a Gaussian reaches until
    its log-scales have grown by ``0.5 log(BIN_COV_GROWTH)`` or its logit by
    ``BIN_LOGIT_GROWTH`` (less a margin for rounding). A list entry whose Gaussian does not
    reach a pixel draws nothing there, so a render through them is the render through lists
    made afresh, pixel for pixel.

    Attributes:
        order: [M] int32 the Gaussians listed, front to back.
        offsets, ids: the tile lists, into ``order``'s rows (``tiles.bin_gaussians``).
        listed: [N] bool, True where a Gaussian is in ``order``.
        scale_room, logit_room: growth left before the lists may miss a pixel.
    """

    order: np.ndarray
    offsets: np.ndarray
    ids: np.ndarray
    listed: np.ndarray
    scale_room: float
    logit_room: float

    def grew(self, log_scales: float, logits: float) -> bool:
        """Spend the largest growth of a step; False once the lists may miss a pixel."""
        self.scale_room -= log_scales
        self.logit_room -= logits
        return self.scale_room >= 0.0 and self.logit_room >= 0.0


# Screen covariances grow at most 25% (scales 12%), opacity logits by 1, before the lists are
# made again: a few dozen fit steps at the default rates stay inside both.
BIN_COV_GROWTH = 1.25
BIN_LOGIT_GROWTH = 1.0
# The rows the lists are made from are rounded to float32; a thousandth of room absorbs it.
_ROOM = 1e-3


def bin_view(
    fv: FixedView, log_scales, logits, sh_dc, width: int, height: int, scratch=None
) -> ViewBins:
    """Tile lists of ``fv``'s view that hold on while the set grows (:class:`ViewBins`;
    ``scratch``: where the projection table they are made from lives, as in
    :func:`project_binned`)."""
    from phgs_cli.raster.scratch import TRANSIENT, empty
    from phgs_cli.raster.tiles import bin_gaussians

    n = log_scales.shape[0]
    proj = empty(scratch, TRANSIENT, (n, PROJ_COLS), np.float32)
    radii = np.empty((n, 2), np.int32)
    grown = replace(fv, eps2d=fv.eps2d * BIN_COV_GROWTH)
    half = np.float32(0.5 * math.log(BIN_COV_GROWTH))
    project(grown, log_scales + half, logits + np.float32(BIN_LOGIT_GROWTH), sh_dc, proj, radii)
    order, _, offsets, ids = bin_gaussians(proj, radii, width, height, fv.order)
    listed = np.zeros(n, bool)
    listed[order] = True
    room = 0.5 * math.log(BIN_COV_GROWTH / (1.0 + _ROOM))
    return ViewBins(order, offsets, ids, listed, room, BIN_LOGIT_GROWTH - _ROOM)


def project_binned(fv: FixedView, bins: ViewBins, log_scales, logits, sh_dc, proj_s,
                   radii, scratch=None) -> bool:  # fmt: skip
    """Fill ``proj_s`` [M, 16] (``bins.order``'s rows) and ``radii`` [N, 2] as ``project``
    and the binning's gather would; a listed Gaussian that is culled gets a row that draws
    nothing (``scratch``: where the full projection table lives,
    :mod:`phgs_cli.raster.scratch`; None: a new one).

    Returns:
        False where a Gaussian drawn is not listed (the lists must be made again).
    """
    from phgs_cli.raster.scratch import TRANSIENT, empty

    proj = empty(scratch, TRANSIENT, (log_scales.shape[0], PROJ_COLS), np.float32)
    project(fv, log_scales, logits, sh_dc, proj, radii)
    if ((radii[:, 0] > 0) & ~bins.listed).any():
        return False
    for_ranges(_gather_listed, len(bins.order), proj, radii, bins.order, proj_s)
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _gather_listed(lo, hi, proj, radii, order, proj_s):
    for k in range(lo, hi):
        g = order[k]
        if radii[g, 0] > 0:
            for c in range(proj.shape[1]):
                proj_s[k, c] = proj[g, c]
        else:  # opacity 0 and no rows: the pixel stage skips it, forward and backward
            for c in range(proj.shape[1]):
                proj_s[k, c] = 0.0
            proj_s[k, EY] = -1.0


def project_backward(fv: FixedView, log_scales, logits, sh_dc, radii, vg, v_log_scales,
                     v_logits, v_sh_dc) -> None:  # fmt: skip
    """Chain the pixel stage's per-Gaussian gradients to scales, opacity logits and SH DC.

    Args:
        vg: [N, 7] float64 gradients with respect to ``conic a, b, c, opacity, r, g, b``
            (``numpy_api.colour_gradients``: the means, and with them the screen position
            and depth, stay fixed).
        v_log_scales [N, 3], v_logits [N], v_sh_dc [N, 3]: float64 outputs, zero-filled.
    """
    for_ranges(
        _backward_range, log_scales.shape[0], fv.geom, log_scales, logits, sh_dc, fv.eps2d,
        radii, vg, v_log_scales, v_logits, v_sh_dc,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _backward_range(lo, hi, geom, log_scales, logits, sh_dc, eps2d, radii, vg, v_log_scales,
                    v_logits, v_sh_dc):  # fmt: skip
    for i in range(lo, hi):
        if radii[i, 0] == 0:
            continue
        g = geom[i]
        op = opacity_of(logits[i])
        v_logits[i] = vg[i, 3] * op * (1.0 - op)
        # The clamp at 0 passes the gradient where its input is >= 0, as torch.clamp_min.
        for ch in range(3):
            col = np.float64(g[RR + ch]) + SH_C0 * np.float64(sh_dc[i, ch])
            v_sh_dc[i, ch] = SH_C0 * vg[i, 4 + ch] if col >= 0.0 else 0.0
        s0 = math.exp(log_scales[i, 0])
        s1 = math.exp(log_scales[i, 1])
        s2 = math.exp(log_scales[i, 2])
        a, b, c = _screen_cov(g, s0, s1, s2, eps2d)
        w00, w01, w11 = cov_gradient(a, b, c, vg[i, 0], vg[i, 1], vg[i, 2])
        # S = sum_k s_k^2 t_k t_k^T: dL/d(log s_k) = 2 s_k^2 t_k^T W t_k.
        for k in range(3):
            sk = s0 if k == 0 else (s1 if k == 1 else s2)
            ta, tb = np.float64(g[T00 + k]), np.float64(g[T10 + k])
            v_log_scales[i, k] = 2.0 * sk * sk * (w00 * ta * ta + 2.0 * w01 * ta * tb
                                                  + w11 * tb * tb)  # fmt: skip


__all__ = [
    "FixedView",
    "ViewBins",
    "bin_view",
    "prepare",
    "project",
    "project_backward",
    "project_binned",
    "PROJ_COLS",
]

# The compiled kernels, the projection's backward first (the cache probe in
# phgs_cli.warmup); also for compile counts in the tests.
KERNELS = (_backward_range, _prepare_range, _project_range, _gather_listed)
