"""Per-Gaussian EWA projection and SH colour (numba), forward and hand-written backward.

Per-Gaussian arithmetic runs in float64 (it is a small share of the time) and is stored in
float32 for the pixel kernels. Conventions are gsplat 1.5.3's; see ``torch_impl.project``.
The backward recomputes the forward quantities instead of storing them, so the forward writes
only what the pixel kernels read.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from phgs_cli.gaussians import rotmat_entries
from phgs_cli.parallel import for_ranges
from phgs_cli.raster import consts
from phgs_cli.raster.sh import sh_basis, sh_basis_vjp

# Columns of the packed [N, 16] float32 array the tile kernels read (one 64-byte row each).
MX, MY, CA, CB, CC, OP, CR, CG, CBL, DZ, SMAX, EX, EY = range(13)
PROJ_COLS = 16

ALPHA_MIN = consts.ALPHA_MIN
EXTEND = consts.EXTEND
CLIP_EXTRA = consts.CLIP - 1.0
# The pixel spans are solved from sigma <= log(255 * o); the margin keeps float rounding from
# dropping a pixel the exact per-pixel test would keep.
SPAN_REL = 1e-3
SPAN_ABS = 1e-3


_rotmat_entries = njit(cache=True, inline="always")(rotmat_entries)


@njit(cache=True, inline="always")
def rotmat(qw, qx, qy, qz):
    """The rotation's 9 entries, then the normalised ``w, x, y, z`` and ``1 / |q|``."""
    inv = 1.0 / max(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz), 1e-12)
    w, x, y, z = qw * inv, qx * inv, qy * inv, qz * inv
    return _rotmat_entries(w, x, y, z) + (w, x, y, z, inv)


@njit(cache=True, inline="always")
def _sandwich(m, s00, s01, s02, s11, s12, s22):
    """``M S M^T`` of a symmetric 3x3 ``S`` (given by its upper triangle), all 9 entries.

    ``m``: any array whose ``[:3, :3]`` is ``M`` (a transposed view works). Computed as
    ``A = M S``, then ``A M^T``; the two triangles round differently, and each caller reads
    the one whose order of sums it wants.
    """
    a00 = m[0, 0] * s00 + m[0, 1] * s01 + m[0, 2] * s02
    a01 = m[0, 0] * s01 + m[0, 1] * s11 + m[0, 2] * s12
    a02 = m[0, 0] * s02 + m[0, 1] * s12 + m[0, 2] * s22
    a10 = m[1, 0] * s00 + m[1, 1] * s01 + m[1, 2] * s02
    a11 = m[1, 0] * s01 + m[1, 1] * s11 + m[1, 2] * s12
    a12 = m[1, 0] * s02 + m[1, 1] * s12 + m[1, 2] * s22
    a20 = m[2, 0] * s00 + m[2, 1] * s01 + m[2, 2] * s02
    a21 = m[2, 0] * s01 + m[2, 1] * s11 + m[2, 2] * s12
    a22 = m[2, 0] * s02 + m[2, 1] * s12 + m[2, 2] * s22
    return (
        a00 * m[0, 0] + a01 * m[0, 1] + a02 * m[0, 2],
        a00 * m[1, 0] + a01 * m[1, 1] + a02 * m[1, 2],
        a00 * m[2, 0] + a01 * m[2, 1] + a02 * m[2, 2],
        a10 * m[0, 0] + a11 * m[0, 1] + a12 * m[0, 2],
        a10 * m[1, 0] + a11 * m[1, 1] + a12 * m[1, 2],
        a10 * m[2, 0] + a11 * m[2, 1] + a12 * m[2, 2],
        a20 * m[0, 0] + a21 * m[0, 1] + a22 * m[0, 2],
        a20 * m[1, 0] + a21 * m[1, 1] + a22 * m[1, 2],
        a20 * m[2, 0] + a21 * m[2, 1] + a22 * m[2, 2],
    )


@njit(cache=True, inline="always")
def _camera_cov(rm, s0, s1, s2, v):
    """Camera-frame covariance ``V R S S R^T V^T`` (6 unique entries) of one Gaussian.

    ``rm``: the rotation tuple of ``rotmat``; ``v``: [4, 4] world-to-camera matrix.
    """
    # M = R diag(s); Sigma = M M^T.
    m00, m01, m02 = rm[0] * s0, rm[1] * s1, rm[2] * s2
    m10, m11, m12 = rm[3] * s0, rm[4] * s1, rm[5] * s2
    m20, m21, m22 = rm[6] * s0, rm[7] * s1, rm[8] * s2
    s00 = m00 * m00 + m01 * m01 + m02 * m02
    s01 = m00 * m10 + m01 * m11 + m02 * m12
    s02 = m00 * m20 + m01 * m21 + m02 * m22
    s11 = m10 * m10 + m11 * m11 + m12 * m12
    s12 = m10 * m20 + m11 * m21 + m12 * m22
    s22 = m20 * m20 + m21 * m21 + m22 * m22
    c = _sandwich(v, s00, s01, s02, s11, s12, s22)
    return c[0], c[1], c[2], c[4], c[5], c[8], m00, m01, m02, m10, m11, m12, m20, m21, m22


@njit(cache=True, inline="always")
def clip_limits(intr):
    fx, fy, cx, cy, w, h = intr[0], intr[1], intr[2], intr[3], intr[4], intr[5]
    tan_x = 0.5 * w / fx
    tan_y = 0.5 * h / fy
    return (
        cx / fx + CLIP_EXTRA * tan_x,
        (w - cx) / fx + CLIP_EXTRA * tan_x,
        cy / fy + CLIP_EXTRA * tan_y,
        (h - cy) / fy + CLIP_EXTRA * tan_y,
    )


@njit(cache=True, inline="always")
def camera_point(means, i, view):
    """Mean ``i`` in float64, world then camera frame: ``px, py, pz, xc, yc, zc``."""
    px, py, pz = np.float64(means[i, 0]), np.float64(means[i, 1]), np.float64(means[i, 2])
    xc = view[0, 0] * px + view[0, 1] * py + view[0, 2] * pz + view[0, 3]
    yc = view[1, 0] * px + view[1, 1] * py + view[1, 2] * pz + view[1, 3]
    zc = view[2, 0] * px + view[2, 1] * py + view[2, 2] * pz + view[2, 3]
    return px, py, pz, xc, yc, zc


@njit(cache=True, inline="always")
def opacity_of(logit):
    return 1.0 / (1.0 + math.exp(-np.float64(logit)))


@njit(cache=True, inline="always")
def _sh_colour(sh, i, nb, px, py, pz, campos):
    """Unclamped SH colour of Gaussian ``i`` along the camera-centre-to-mean direction.

    Returns:
        ``r, g, b``, the basis tuple, the unit direction ``ux, uy, uz`` and ``1 / |dir|``.
    """
    dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
    dn = 1.0 / max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
    ux, uy, uz = dx * dn, dy * dn, dz * dn
    bs = sh_basis(ux, uy, uz)
    r = 0.5
    g = 0.5
    bl = 0.5
    for k in range(nb):
        bk = bs[k]
        r += bk * sh[i, k, 0]
        g += bk * sh[i, k, 1]
        bl += bk * sh[i, k, 2]
    return r, g, bl, bs, ux, uy, uz, dn


@njit(cache=True, inline="always")
def _gaussian_cov(quats, log_scales, i, view):
    """Gaussian ``i``'s rotation tuple (``rotmat``), scales and camera covariance tuple."""
    rm = rotmat(quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3])
    s0 = math.exp(log_scales[i, 0])
    s1 = math.exp(log_scales[i, 1])
    s2 = math.exp(log_scales[i, 2])
    return rm, s0, s1, s2, _camera_cov(rm, s0, s1, s2, view)


@njit(cache=True, inline="always")
def _cov2d(xc, yc, zc, cv, fx, fy, limits, eps2d):
    """EWA screen covariance ``J C J^T + eps2d I`` with gsplat's clipped Jacobian.

    ``cv``: the camera covariance tuple of ``_camera_cov``; ``limits``: ``clip_limits``.

    Returns:
        ``a, b, c`` (its upper triangle), the Jacobian's ``j00, j02, j11, j12``, ``rz = 1/z``,
        the clipped ``u, v`` and the unclipped ``ur, vr`` (``x/z, y/z``).
    """
    c00, c01, c02, c11, c12, c22 = cv[0], cv[1], cv[2], cv[3], cv[4], cv[5]
    lxn, lxp, lyn, lyp = limits
    rz = 1.0 / zc
    ur = xc * rz
    vr = yc * rz
    u = min(max(ur, -lxn), lxp)
    v = min(max(vr, -lyn), lyp)
    # J = [[fx/z, 0, -fx u/z], [0, fy/z, -fy v/z]] with the clipped u = x'/z, v = y'/z.
    j00, j02 = fx * rz, -fx * u * rz
    j11, j12 = fy * rz, -fy * v * rz
    a = j00 * (j00 * c00 + j02 * c02) + j02 * (j00 * c02 + j02 * c22) + eps2d
    b = j00 * (j11 * c01 + j12 * c02) + j02 * (j11 * c12 + j12 * c22)
    c = j11 * (j11 * c11 + j12 * c12) + j12 * (j11 * c12 + j12 * c22) + eps2d
    return a, b, c, j00, j02, j11, j12, rz, u, v, ur, vr


@njit(cache=True, inline="always")
def pack_row(row, mx, my, a, b, c, det, op, r, g, bl, z):
    """Write one visible Gaussian's packed row: position, conic (the inverse of the screen
    covariance ``a, b, c`` of determinant ``det``), opacity, clamped colour, depth, span."""
    idet = 1.0 / det
    smax = math.log(op / ALPHA_MIN) * (1.0 + SPAN_REL) + SPAN_ABS
    row[MX] = mx
    row[MY] = my
    row[CA] = c * idet
    row[CB] = -b * idet
    row[CC] = a * idet
    row[OP] = op
    row[CR] = max(r, 0.0)
    row[CG] = max(g, 0.0)
    row[CBL] = max(bl, 0.0)
    row[DZ] = z
    row[SMAX] = smax
    # Half extents of the ellipse sigma <= smax (as a quadratic form: sqrt(2 smax cov_ii)).
    row[EX] = math.sqrt(2.0 * smax * a)
    row[EY] = math.sqrt(2.0 * smax * c)


@njit(cache=True, inline="always")
def cov_gradient(a, b, c, g_ca, g_cb, g_cc):
    """dL/dS (``w00, w01, w11``) of the screen covariance ``S = [[a, b], [b, c]]`` from the
    gradients of its conic's packed entries (``CA, CB, CC``).

    Conic Q = S^-1 with dL/dQ as a symmetric matrix G (the off-diagonal entry is used once in
    sigma, so each of G01, G10 gets half of its gradient); dL/dS = -Q G Q.
    """
    idet = 1.0 / (a * c - b * b)
    q00, q01, q11 = c * idet, -b * idet, a * idet
    g00, g01, g11 = g_ca, 0.5 * g_cb, g_cc
    t00 = g00 * q00 + g01 * q01
    t01 = g00 * q01 + g01 * q11
    t10 = g01 * q00 + g11 * q01
    t11 = g01 * q01 + g11 * q11
    return -(q00 * t00 + q01 * t10), -(q00 * t01 + q01 * t11), -(q01 * t01 + q11 * t11)


def project_forward(
    means, quats, log_scales, logits, sh, degree, view, campos, intr, eps2d, near, far, proj, radii
):
    """Project N Gaussians; fill ``proj`` [N, 16] float32 and ``radii`` [N, 2] int32.

    Args:
        means, quats, log_scales, logits, sh: float32 parameters, [N, 3], [N, 4], [N, 3], [N],
            [N, K, 3].
        degree: SH degree to evaluate, 0..3, with (degree+1)^2 <= K.
        view: [4, 4] float64 world-to-camera; campos: [3] float64 camera centre (world).
        intr: [6] float64 ``fx, fy, cx, cy, width, height``.

    Culled Gaussians get radii (0, 0); their ``proj`` rows are left untouched.
    """
    for_ranges(
        _project_forward_range, means.shape[0], means, quats, log_scales, logits, sh,
        int(degree), view, campos, intr, float(eps2d), float(near), float(far), proj, radii,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _project_forward_range(
    lo, hi, means, quats, log_scales, logits, sh, degree, view, campos, intr, eps2d, near, far,
    proj, radii,
):  # fmt: skip
    fx, fy, cx, cy, w, h = intr[0], intr[1], intr[2], intr[3], intr[4], intr[5]
    limits = clip_limits(intr)
    nb = (degree + 1) * (degree + 1)
    for i in range(lo, hi):
        radii[i, 0] = 0
        radii[i, 1] = 0
        px, py, pz, xc, yc, zc = camera_point(means, i, view)
        if not (zc > near and zc < far):
            continue
        op = opacity_of(logits[i])
        if op < ALPHA_MIN:
            continue
        cv = _gaussian_cov(quats, log_scales, i, view)[4]
        a, b, c, _, _, _, _, rz, _, _, _, _ = _cov2d(xc, yc, zc, cv, fx, fy, limits, eps2d)
        det = a * c - b * b
        if not det > 0.0:
            continue
        rx = math.ceil(EXTEND * math.sqrt(a))
        ry = math.ceil(EXTEND * math.sqrt(c))
        mx = fx * xc * rz + cx
        my = fy * yc * rz + cy
        if not (mx + rx > 0 and mx - rx < w and my + ry > 0 and my - ry < h):
            continue
        r, g, bl = _sh_colour(sh, i, nb, px, py, pz, campos)[:3]
        pack_row(proj[i], mx, my, a, b, c, det, op, r, g, bl, zc)
        radii[i, 0] = np.int32(rx)
        radii[i, 1] = np.int32(ry)


def project_backward(
    means, quats, log_scales, logits, sh, degree, view, campos, intr, eps2d, radii, vg,
    v_means, v_quats, v_log_scales, v_logits, v_sh,
):  # fmt: skip
    """Chain the per-Gaussian gradients of the pixel stage back to the parameters.

    Args:
        vg: [N, 10] float64 gradients with respect to ``mx, my, conic a, b, c, opacity,
            r, g, b, depth`` (the quantities the pixel kernels read).
        v_*: float64 outputs, zero-filled, shaped as the parameters.
    """
    for_ranges(
        _project_backward_range, means.shape[0], means, quats, log_scales, logits, sh,
        int(degree), view, campos, intr, float(eps2d), radii, vg, v_means, v_quats,
        v_log_scales, v_logits, v_sh,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _project_backward_range(
    lo, hi, means, quats, log_scales, logits, sh, degree, view, campos, intr, eps2d, radii, vg,
    v_means, v_quats, v_log_scales, v_logits, v_sh,
):  # fmt: skip
    fx, fy = intr[0], intr[1]
    limits = clip_limits(intr)
    lxn, lxp, lyn, lyp = limits
    view_t = view.T
    nb = (degree + 1) * (degree + 1)
    for i in range(lo, hi):
        if radii[i, 0] == 0:
            continue
        g_mx, g_my, g_ca, g_cb, g_cc = vg[i, 0], vg[i, 1], vg[i, 2], vg[i, 3], vg[i, 4]
        g_op, g_r, g_g, g_b, g_z = vg[i, 5], vg[i, 6], vg[i, 7], vg[i, 8], vg[i, 9]
        px, py, pz, xc, yc, zc = camera_point(means, i, view)
        op = opacity_of(logits[i])
        v_logits[i] = g_op * op * (1.0 - op)

        # --- SH colour: rgb = max(sum_k b_k(d) sh_k + 0.5, 0), d = (p - campos) / |p - campos|
        r, g, bl, bs, ux, uy, uz, dn = _sh_colour(sh, i, nb, px, py, pz, campos)
        # The clamp passes the gradient where its input is >= 0, as torch.clamp_min does.
        vr = g_r if r >= 0.0 else 0.0
        vgc = g_g if g >= 0.0 else 0.0
        vb = g_b if bl >= 0.0 else 0.0
        for k in range(nb):
            v_sh[i, k, 0] = bs[k] * vr
            v_sh[i, k, 1] = bs[k] * vgc
            v_sh[i, k, 2] = bs[k] * vb
        gdx, gdy, gdz = sh_basis_vjp(degree, ux, uy, uz, sh, i, vr, vgc, vb)
        # Through the normalisation: (I - u u^T) g / |dir|.
        ug = ux * gdx + uy * gdy + uz * gdz
        vpx = (gdx - ux * ug) * dn
        vpy = (gdy - uy * ug) * dn
        vpz = (gdz - uz * ug) * dn

        # --- covariance chain
        rm, s0, s1, s2, cv = _gaussian_cov(quats, log_scales, i, view)
        c00, c01, c02, c11, c12, c22 = cv[0], cv[1], cv[2], cv[3], cv[4], cv[5]
        a, b, c, j00, j02, j11, j12, rz, u, v, ur, vr_ = _cov2d(
            xc, yc, zc, cv, fx, fy, limits, eps2d
        )
        w00, w01, w11 = cov_gradient(a, b, c, g_ca, g_cb, g_cc)
        # S = J C J^T (+ eps I): dL/dC = J^T W J, dL/dJ = 2 W J C.
        # J rows: r0 = (j00, 0, j02), r1 = (0, j11, j12).
        vc00 = j00 * j00 * w00
        vc01 = j00 * j11 * w01
        vc02 = j00 * j02 * w00 + j00 * j12 * w01
        vc11 = j11 * j11 * w11
        vc12 = j11 * j02 * w01 + j11 * j12 * w11
        vc22 = j02 * j02 * w00 + 2.0 * j02 * j12 * w01 + j12 * j12 * w11
        # Full symmetric dL/dC: off-diagonals above are the (i, j) entries; (j, i) equal them.
        # (W J)_{row k} then times C, only columns 0 and 2 of J's first row and 1, 2 of the
        # second are needed.
        wj00 = w00 * j00
        wj02 = w00 * j02 + w01 * j12
        wj01 = w01 * j11
        wj10 = w01 * j00
        wj11 = w11 * j11
        wj12 = w01 * j02 + w11 * j12
        # (W J C)_{ab} for the J entries that depend on the mean: J00, J02, J11, J12.
        vj00 = 2.0 * (wj00 * c00 + wj01 * c01 + wj02 * c02)
        vj02 = 2.0 * (wj00 * c02 + wj01 * c12 + wj02 * c22)
        vj11 = 2.0 * (wj10 * c01 + wj11 * c11 + wj12 * c12)
        vj12 = 2.0 * (wj10 * c02 + wj11 * c12 + wj12 * c22)
        # Camera-frame mean gradient: means2d, depth and the Jacobian.
        vxc = fx * rz * g_mx
        vyc = fy * rz * g_my
        vzc = -(fx * xc * g_mx + fy * yc * g_my) * rz * rz + g_z
        rz2 = rz * rz
        vzc += -fx * rz2 * vj00 - fy * rz2 * vj11
        # J02 = -fx u / z with u = clamp(x / z): u follows x and z only when not clipped.
        vzc += fx * u * rz2 * vj02 + fy * v * rz2 * vj12
        if -lxn <= ur <= lxp:
            vxc += -fx * rz2 * vj02
            vzc += fx * ur * rz2 * vj02
        if -lyn <= vr_ <= lyp:
            vyc += -fy * rz2 * vj12
            vzc += fy * vr_ * rz2 * vj12
        vpx += view[0, 0] * vxc + view[1, 0] * vyc + view[2, 0] * vzc
        vpy += view[0, 1] * vxc + view[1, 1] * vyc + view[2, 1] * vzc
        vpz += view[0, 2] * vxc + view[1, 2] * vyc + view[2, 2] * vzc
        v_means[i, 0] = vpx
        v_means[i, 1] = vpy
        v_means[i, 2] = vpz

        # World covariance: dL/dSigma = V^T dL/dC V, symmetric; read from the lower triangle,
        # which sums dC V first and then V^T (dC V).
        f = _sandwich(view_t, vc00, vc01, vc02, vc11, vc12, vc22)
        f00, f01, f02, f11, f12, f22 = f[0], f[3], f[6], f[4], f[7], f[8]
        # Sigma = M M^T: dL/dM = 2 F M.
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = (
            cv[6], cv[7], cv[8], cv[9], cv[10], cv[11], cv[12], cv[13], cv[14],
        )  # fmt: skip
        gm00 = 2.0 * (f00 * m00 + f01 * m10 + f02 * m20)
        gm01 = 2.0 * (f00 * m01 + f01 * m11 + f02 * m21)
        gm02 = 2.0 * (f00 * m02 + f01 * m12 + f02 * m22)
        gm10 = 2.0 * (f01 * m00 + f11 * m10 + f12 * m20)
        gm11 = 2.0 * (f01 * m01 + f11 * m11 + f12 * m21)
        gm12 = 2.0 * (f01 * m02 + f11 * m12 + f12 * m22)
        gm20 = 2.0 * (f02 * m00 + f12 * m10 + f22 * m20)
        gm21 = 2.0 * (f02 * m01 + f12 * m11 + f22 * m21)
        gm22 = 2.0 * (f02 * m02 + f12 * m12 + f22 * m22)
        # M = R diag(s).
        v_log_scales[i, 0] = (gm00 * rm[0] + gm10 * rm[3] + gm20 * rm[6]) * s0
        v_log_scales[i, 1] = (gm01 * rm[1] + gm11 * rm[4] + gm21 * rm[7]) * s1
        v_log_scales[i, 2] = (gm02 * rm[2] + gm12 * rm[5] + gm22 * rm[8]) * s2
        r00, r01, r02 = gm00 * s0, gm01 * s1, gm02 * s2
        r10, r11, r12 = gm10 * s0, gm11 * s1, gm12 * s2
        r20, r21, r22 = gm20 * s0, gm21 * s1, gm22 * s2
        w, x, y, z, qinv = rm[9], rm[10], rm[11], rm[12], rm[13]
        gw = 2.0 * (-z * r01 + y * r02 + z * r10 - x * r12 - y * r20 + x * r21)
        gx = 2.0 * (y * r01 + z * r02 + y * r10 - 2 * x * r11 - w * r12 + z * r20 + w * r21
                    - 2 * x * r22)  # fmt: skip
        gy = 2.0 * (-2 * y * r00 + x * r01 + w * r02 + x * r10 + z * r12 - w * r20 + z * r21
                    - 2 * y * r22)  # fmt: skip
        gz = 2.0 * (-2 * z * r00 - w * r01 + x * r02 + w * r10 - 2 * z * r11 + y * r12 + x * r20
                    + y * r21)  # fmt: skip
        # Through the quaternion normalisation.
        dq = w * gw + x * gx + y * gy + z * gz
        v_quats[i, 0] = (gw - w * dq) * qinv
        v_quats[i, 1] = (gx - x * dq) * qinv
        v_quats[i, 2] = (gy - y * dq) * qinv
        v_quats[i, 3] = (gz - z * dq) * qinv
