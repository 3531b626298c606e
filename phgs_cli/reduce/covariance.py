"""3x3 covariance algebra of the merge: covariances from quaternions and scales and back,
ellipsoid areas, and the weighted moment match of a pair.

Covariances are carried as [N, 6] rows ``xx xy xz yy yz zz``; the scalar helpers compiled
with ``inline="always"`` are for the merge's kernels (no temporary arrays in their loops).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges

EPS_COV = 1e-8
_ELLIPSOID_P = 1.6075  # Knud Thomsen's approximation of an ellipsoid's surface area


def covariances(quats: np.ndarray, log_scales: np.ndarray) -> np.ndarray:
    """[N, 4] quaternions (w first) and [N, 3] log-scales -> [N, 6] covariances.

    Returns:
        ``xx, xy, xz, yy, yz, zz`` of ``R diag(s^2) R^T``, float64.
    """
    q = np.ascontiguousarray(quats, dtype=np.float64)
    out = np.empty((q.shape[0], 6))
    for_ranges(_covariances_range, q.shape[0], q,
               np.ascontiguousarray(log_scales, dtype=np.float64), out)  # fmt: skip
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _covariances_range(lo, hi, quats, log_scales, out):
    r = np.empty((3, 3))  # one for the range: an allocation per Gaussian costs more
    for i in range(lo, hi):
        w, x, y, z = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        inv = 1.0 / max(np.sqrt(w * w + x * x + y * y + z * z), 1e-12)
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
        r[0, 0], r[0, 1], r[0, 2] = (
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
        )
        r[1, 0], r[1, 1], r[1, 2] = (
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
        )
        r[2, 0], r[2, 1], r[2, 2] = (
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        )
        v0 = np.exp(2.0 * log_scales[i, 0])
        v1 = np.exp(2.0 * log_scales[i, 1])
        v2 = np.exp(2.0 * log_scales[i, 2])
        o = 0
        for a in range(3):
            for b in range(a, 3):
                out[i, o] = r[a, 0] * r[b, 0] * v0 + r[a, 1] * r[b, 1] * v1 + r[a, 2] * r[b, 2] * v2
                o += 1


def ellipsoid_area(s0, s1, s2):
    """Surface area of an ellipsoid with semi-axes ``s0, s1, s2`` (Thomsen, p = 1.6075)."""
    p = _ELLIPSOID_P
    a = (s0 * s1) ** p + (s0 * s2) ** p + (s1 * s2) ** p
    return 4.0 * np.pi * (a / 3.0) ** (1.0 / p)


@njit(cache=True, inline="always")
def _area(s0, s1, s2):
    p = 1.6075
    a = (s0 * s1) ** p + (s0 * s2) ** p + (s1 * s2) ** p
    return 4.0 * np.pi * (a / 3.0) ** (1.0 / p)


@njit(cache=True, inline="always")
def _sym_eigvals(xx, xy, xz, yy, yz, zz):
    """Eigenvalues (descending) of a symmetric 3x3 matrix, closed form (Smith 1961)."""
    q = (xx + yy + zz) / 3.0
    p1 = xy * xy + xz * xz + yz * yz
    if p1 <= 1e-30:
        a, b, c = xx, yy, zz
        if a < b:
            a, b = b, a
        if b < c:
            b, c = c, b
        if a < b:
            a, b = b, a
        return a, b, c
    p2 = (xx - q) ** 2 + (yy - q) ** 2 + (zz - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    b00, b11, b22 = (xx - q) / p, (yy - q) / p, (zz - q) / p
    b01, b02, b12 = xy / p, xz / p, yz / p
    det = (
        b00 * (b11 * b22 - b12 * b12)
        - b01 * (b01 * b22 - b12 * b02)
        + b02 * (b01 * b12 - b11 * b02)
    )
    r = min(max(det / 2.0, -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    e0 = q + 2.0 * p * np.cos(phi)
    e2 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return e0, 3.0 * q - e0 - e2, e2


@njit(cache=True, inline="always")
def det_sym(xx, xy, xz, yy, yz, zz):
    return xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)


@njit(cache=True, inline="always")
def adjugate(xx, xy, xz, yy, yz, zz):
    """Cofactors (xx xy xz yy yz zz) and determinant of a symmetric 3x3 matrix."""
    c00 = yy * zz - yz * yz
    c01 = xz * yz - xy * zz
    c02 = xy * yz - xz * yy
    c11 = xx * zz - xz * xz
    c12 = xy * xz - xx * yz
    c22 = xx * yy - xy * xy
    return c00, c01, c02, c11, c12, c22, xx * c00 + xy * c01 + xz * c02


def chol_inv(cov):
    """Per Gaussian: lower Cholesky factor [N, 6] (l00 l10 l11 l20 l21 l22), inverse
    covariance [N, 6] (xx xy xz yy yz zz) and log-determinant [N]."""
    n = cov.shape[0]
    chol = np.empty((n, 6))
    inv = np.empty((n, 6))
    logdet = np.empty(n)
    for_ranges(_chol_inv_range, n, cov, chol, inv, logdet)
    return chol, inv, logdet


@njit(cache=True, nogil=True)
def _chol_inv_range(lo, hi, cov, chol, inv, logdet):
    for i in range(lo, hi):
        a00, a01, a02 = cov[i, 0] + EPS_COV, cov[i, 1], cov[i, 2]
        a11, a12, a22 = cov[i, 3] + EPS_COV, cov[i, 4], cov[i, 5] + EPS_COV
        l00 = np.sqrt(max(a00, 1e-30))
        l10 = a01 / l00
        l20 = a02 / l00
        l11 = np.sqrt(max(a11 - l10 * l10, 1e-30))
        l21 = (a12 - l20 * l10) / l11
        l22 = np.sqrt(max(a22 - l20 * l20 - l21 * l21, 1e-30))
        chol[i, 0], chol[i, 1], chol[i, 2] = l00, l10, l11
        chol[i, 3], chol[i, 4], chol[i, 5] = l20, l21, l22
        logdet[i] = 2.0 * (np.log(l00) + np.log(l11) + np.log(l22))
        c00, c01, c02, c11, c12, c22, det = adjugate(a00, a01, a02, a11, a12, a22)
        det = max(det, 1e-300)
        inv[i, 0], inv[i, 1], inv[i, 2] = c00 / det, c01 / det, c02 / det
        inv[i, 3], inv[i, 4], inv[i, 5] = c11 / det, c12 / det, c22 / det


def sym_eigh(cov):
    """Eigen-decompositions of [M, 6] symmetric 3x3 matrices (xx xy xz yy yz zz).

    Cyclic Jacobi rotations to float64 round-off (a handful of sweeps for a 3x3), one
    matrix per iteration in parallel: numpy's batched ``eigh`` spends most of its time in
    per-matrix LAPACK overhead at this size.

    Returns:
        ``vals`` [M, 3] eigenvalues, ``vecs`` [M, 3, 3] with eigenvector ``a`` in column
        ``a``, a right-handed rotation (determinant +1).
    """
    m = cov.shape[0]
    vals = np.empty((m, 3))
    vecs = np.empty((m, 3, 3))
    for_ranges(_eigh_range, m, np.ascontiguousarray(cov, dtype=np.float64), vals, vecs)
    return vals, vecs


@njit(cache=True, nogil=True, error_model="numpy")
def _eigh_range(lo, hi, cov, vals, vecs):
    # One pair of 3x3 work arrays for the range: an allocation per matrix costs more.
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    for t in range(lo, hi):
        a[0, 0], a[0, 1], a[0, 2] = cov[t, 0], cov[t, 1], cov[t, 2]
        a[1, 0], a[1, 1], a[1, 2] = cov[t, 1], cov[t, 3], cov[t, 4]
        a[2, 0], a[2, 1], a[2, 2] = cov[t, 2], cov[t, 4], cov[t, 5]
        v[:] = 0.0
        v[0, 0], v[1, 1], v[2, 2] = 1.0, 1.0, 1.0
        for _ in range(32):
            off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
            diag = a[0, 0] ** 2 + a[1, 1] ** 2 + a[2, 2] ** 2
            if off <= 1e-30 * diag or off == 0.0:
                break
            for pair in range(3):  # (p, q) = (0, 1), (0, 2), (1, 2); a range: one body
                p, q = pair // 2, 1 + (pair + 1) // 2
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                tt = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    tt = -tt
                c = 1.0 / np.sqrt(tt * tt + 1.0)
                s = tt * c
                for r in range(3):  # A <- A J: columns p, q
                    arp, arq = a[r, p], a[r, q]
                    a[r, p] = c * arp - s * arq
                    a[r, q] = s * arp + c * arq
                for r in range(3):  # A <- J^T A: rows p, q
                    apr, aqr = a[p, r], a[q, r]
                    a[p, r] = c * apr - s * aqr
                    a[q, r] = s * apr + c * aqr
                for r in range(3):
                    vrp, vrq = v[r, p], v[r, q]
                    v[r, p] = c * vrp - s * vrq
                    v[r, q] = s * vrp + c * vrq
        det = (
            v[0, 0] * (v[1, 1] * v[2, 2] - v[1, 2] * v[2, 1])
            - v[0, 1] * (v[1, 0] * v[2, 2] - v[1, 2] * v[2, 0])
            + v[0, 2] * (v[1, 0] * v[2, 1] - v[1, 1] * v[2, 0])
        )
        for r in range(3):
            vals[t, r] = a[r, r]
            for col in range(3):
                vecs[t, r, col] = v[r, col]
        if det < 0.0:
            for r in range(3):
                vecs[t, r, 2] = -vecs[t, r, 2]


def rotmat_to_quat(rot: np.ndarray) -> np.ndarray:
    """[N, 3, 3] rotation matrices -> [N, 4] unit quaternions, w first (Shepperd's method)."""
    rot = np.ascontiguousarray(rot, dtype=np.float64)
    q = np.empty((rot.shape[0], 4))
    for_ranges(_quat_range, rot.shape[0], rot, q)
    return q


@njit(cache=True, nogil=True, error_model="numpy")
def _quat_range(lo, hi, r, q):
    for n in range(lo, hi):
        tr = r[n, 0, 0] + r[n, 1, 1] + r[n, 2, 2]
        a, b, c = r[n, 2, 1] - r[n, 1, 2], r[n, 0, 2] - r[n, 2, 0], r[n, 1, 0] - r[n, 0, 1]
        d, e, f = r[n, 0, 1] + r[n, 1, 0], r[n, 0, 2] + r[n, 2, 0], r[n, 1, 2] + r[n, 2, 1]
        w2 = 1 + tr
        x2 = 1 + 2 * r[n, 0, 0] - tr
        y2 = 1 + 2 * r[n, 1, 1] - tr
        z2 = 1 + 2 * r[n, 2, 2] - tr
        # The candidate with the largest diagonal term (4 q_k^2) is the numerically stable
        # one (the first of equal ones).
        k, top = 0, w2
        if x2 > top:
            k, top = 1, x2
        if y2 > top:
            k, top = 2, y2
        if z2 > top:
            k = 3
        if k == 0:
            q0, q1, q2, q3 = w2, a, b, c
        elif k == 1:
            q0, q1, q2, q3 = a, x2, d, e
        elif k == 2:
            q0, q1, q2, q3 = b, d, y2, f
        else:
            q0, q1, q2, q3 = c, e, f, z2
        norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        sign = -1.0 if q0 / norm < 0 else 1.0
        q[n, 0] = q0 / norm * sign
        q[n, 1] = q1 / norm * sign
        q[n, 2] = q2 / norm * sign
        q[n, 3] = q3 / norm * sign


@njit(cache=True, inline="always")
def pair_moments(mu, cov, mass, i, j, m, s):
    """Weight share of i and summed weight of the pair (i, j); the merged mean into ``m`` [3]
    and the merged covariance into ``s`` [6] (scalar code: no temporary arrays)."""
    w = mass[i] + mass[j]
    pi = mass[i] / w if w > 0 else 0.5
    pj = 1.0 - pi
    for a in range(3):
        m[a] = pi * mu[i, a] + pj * mu[j, a]
    di0, di1, di2 = mu[i, 0] - m[0], mu[i, 1] - m[1], mu[i, 2] - m[2]
    dj0, dj1, dj2 = mu[j, 0] - m[0], mu[j, 1] - m[1], mu[j, 2] - m[2]
    s[0] = pi * (di0 * di0 + cov[i, 0]) + pj * (dj0 * dj0 + cov[j, 0]) + EPS_COV
    s[1] = pi * (di0 * di1 + cov[i, 1]) + pj * (dj0 * dj1 + cov[j, 1])
    s[2] = pi * (di0 * di2 + cov[i, 2]) + pj * (dj0 * dj2 + cov[j, 2])
    s[3] = pi * (di1 * di1 + cov[i, 3]) + pj * (dj1 * dj1 + cov[j, 3]) + EPS_COV
    s[4] = pi * (di1 * di2 + cov[i, 4]) + pj * (dj1 * dj2 + cov[j, 4])
    s[5] = pi * (di2 * di2 + cov[i, 5]) + pj * (dj2 * dj2 + cov[j, 5]) + EPS_COV
    return pi, w


@njit(cache=True, inline="always")
def pair_share_det(mu, cov, mass, i, j):
    """Weight share of i and |merged covariance| of the pair, as :func:`pair_moments`
    computes them, without its arrays (a heap allocation per pair in the hot loop)."""
    w = mass[i] + mass[j]
    pi = mass[i] / w if w > 0 else 0.5
    pj = 1.0 - pi
    # mu_i - m = pj (mu_i - mu_j), mu_j - m = -pi (mu_i - mu_j): the spread is pi pj d d^T.
    d0, d1, d2 = mu[i, 0] - mu[j, 0], mu[i, 1] - mu[j, 1], mu[i, 2] - mu[j, 2]
    f = pi * pj
    xx = pi * cov[i, 0] + pj * cov[j, 0] + f * d0 * d0 + EPS_COV
    xy = pi * cov[i, 1] + pj * cov[j, 1] + f * d0 * d1
    xz = pi * cov[i, 2] + pj * cov[j, 2] + f * d0 * d2
    yy = pi * cov[i, 3] + pj * cov[j, 3] + f * d1 * d1 + EPS_COV
    yz = pi * cov[i, 4] + pj * cov[j, 4] + f * d1 * d2
    zz = pi * cov[i, 5] + pj * cov[j, 5] + f * d2 * d2 + EPS_COV
    return pi, det_sym(xx, xy, xz, yy, yz, zz)


@njit(cache=True, inline="always")
def merged_alpha(s, w):
    e0, e1, e2 = _sym_eigvals(s[0], s[1], s[2], s[3], s[4], s[5])
    area = _area(np.sqrt(max(e0, 1e-18)), np.sqrt(max(e1, 1e-18)), np.sqrt(max(e2, 1e-18)))
    return min(1.0, w / max(area, 1e-30))


# The compiled kernels, for compile counts (tests) and cache probes (phgs_cli.warmup).
KERNELS = (_covariances_range, _eigh_range, _chol_inv_range, _quat_range)
