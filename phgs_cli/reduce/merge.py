"""Reduction by merging: neighbouring Gaussians become one moment-matched Gaussian.

Deleting a Gaussian leaves its footprint uncovered; merging it into a neighbour keeps the
coverage (a 2-per-pixel backbone grid is full of near-duplicates). The reduction works in
passes until exactly ``m`` remain:

1. candidate pairs: each Gaussian and its ``k`` nearest centres in 3D (a k-d tree on the
   first pass, so any file works, grid-ordered or not; later passes carry the lists through
   the merges, :func:`contract_neighbours`);
2. the cost of merging each pair: how far the merged Gaussian is from the pair's mixture as
   densities (KL, :func:`kl_costs`) plus their colour difference (``cost="l2"``: the squared
   L2 distance between the emitted fields, as splat-transform's decimator scores it), scaled
   up where the source image has edges so flat regions merge first and detail stays;
3. the cheapest disjoint pairs are merged (at most ``pass_share`` of the set per pass).

The Gaussians are put in Z-order first (:func:`spatial_order`), so that a Gaussian's
candidates lie near it in memory too.

A merge is the weighted moment match of Runnalls (2007) with weights ``w_i = alpha_i *
area_i`` (opacity times ellipsoid surface area, the splat's "ink"): ``mu = sum w_i mu_i / w``,
``Sigma = sum w_i (Sigma_i + d_i d_i^T) / w``, colour and SH weighted the same way, and the
opacity ``min(1, w / area(Sigma))`` so the merged splat carries the ink its parts did.
Covariances are carried through the passes; quaternions and log-scales are recomputed only
for Gaussians that were merged, so an untouched Gaussian is written bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import MAX_LOG_SCALE, SH_C0, GaussianSet, logit, sigmoid
from phgs_cli.parallel import for_ranges
from phgs_cli.profiling import span

# splat-transform's colour weight (4 pi 1e-6 in base-colour space): keeps light and dark
# splats from merging colour-blind where the field term is tiny.
COLOR_WEIGHT = 4.0 * np.pi * 1e-6
EPS_COV = 1e-8
_ELLIPSOID_P = 1.6075  # Knud Thomsen's approximation of an ellipsoid's surface area
# fastmath without nnan / ninf: the cost kernels store inf for a Gaussian's own index.
_FAST = {"contract", "arcp", "nsz", "reassoc", "afn"}


@dataclass(frozen=True)
class MergeOptions:
    """How the merge decimator works.

    Attributes:
        neighbours: candidate partners per Gaussian (k of the k-d tree query).
        edge_weight: merge cost multiplier per unit of source-image edge response at the
            pair's pixels (``cost * (1 + edge_weight * E)``); 0 ignores the image.
        pass_share: the most of the current set merged in one pass (0 < share <= 0.5).
        depth_power: the cost is divided by the pair's source-camera depth to this power.
            The field error grows with a splat's world size, and a single view's far
            splats are large in the world but no larger on screen: 0 scores in the world
            (as splat-transform does), larger values spend the budget more evenly over the
            image.
        cost: ``kl``: how far the merged Gaussian is from the pair's mixture as densities
            (KL divergence, scale-free) plus the squared difference of their colour and SH
            coefficients; ``l2``: the squared L2 distance between the emitted fields (grows
            with splat size) plus a small colour term.
    """

    neighbours: int = 8
    edge_weight: float = 16.0
    pass_share: float = 0.5
    depth_power: float = 0.0
    cost: str = "kl"

    def __post_init__(self):
        if not 1 <= self.neighbours <= 64:
            raise UsageError(f"merge neighbours must be 1..64, got {self.neighbours}")
        if not (np.isfinite(self.edge_weight) and self.edge_weight >= 0):
            raise UsageError(f"merge edge weight must be >= 0, got {self.edge_weight}")
        if not 0 < self.pass_share <= 0.5:
            raise UsageError(f"merge pass share must be in (0, 0.5], got {self.pass_share}")
        if self.cost not in ("kl", "l2"):
            raise UsageError(f"merge cost must be kl or l2, got {self.cost!r}")
        if not (np.isfinite(self.depth_power) and 0 <= self.depth_power <= 4):
            raise UsageError(f"merge depth power must be in [0, 4], got {self.depth_power}")


@dataclass
class MergeResult:
    """The merged set and where each output Gaussian came from.

    Attributes:
        gaussians: the ``m`` Gaussians, ordered by ``representative``.
        representative: [m] index into the input of each output's heaviest part (its own
            index when it was not merged); per-vertex extras (normals) come from it.
        parts: [m] how many input Gaussians each output holds.
        passes: merge passes run.
    """

    gaussians: GaussianSet
    representative: np.ndarray
    parts: np.ndarray
    passes: int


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
    for i in range(lo, hi):
        w, x, y, z = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        inv = 1.0 / max(np.sqrt(w * w + x * x + y * y + z * z), 1e-12)
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
        r = np.empty((3, 3))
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
def _det_sym(xx, xy, xz, yy, yz, zz):
    return xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)


@njit(cache=True, inline="always")
def _adjugate(xx, xy, xz, yy, yz, zz):
    """Cofactors (xx xy xz yy yz zz) and determinant of a symmetric 3x3 matrix."""
    c00 = yy * zz - yz * yz
    c01 = xz * yz - xy * zz
    c02 = xy * yz - xz * yy
    c11 = xx * zz - xz * xz
    c12 = xy * xz - xx * yz
    c22 = xx * yy - xy * xy
    return c00, c01, c02, c11, c12, c22, xx * c00 + xy * c01 + xz * c02


@njit(cache=True, inline="always")
def _overlap(sd_a, sd_b, xx, xy, xz, yy, yz, zz, dx, dy, dz):
    """<G_a, G_b> of two unnormalised Gaussians, given sqrt|S_a|, sqrt|S_b|, S_a + S_b, d."""
    c00, c01, c02, c11, c12, c22, det = _adjugate(xx, xy, xz, yy, yz, zz)
    det = max(det, 1e-30)
    quad = (
        c00 * dx * dx + c11 * dy * dy + c22 * dz * dz
        + 2.0 * (c01 * dx * dy + c02 * dx * dz + c12 * dy * dz)
    ) / det  # fmt: skip
    return (2.0 * np.pi) ** 1.5 * sd_a * sd_b / np.sqrt(det) * np.exp(-0.5 * quad)


@njit(cache=True, inline="always")
def _pair_moments(mu, cov, mass, i, j, m, s):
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
def _pair_share_det(mu, cov, mass, i, j):
    """Weight share of i and |merged covariance| of the pair, as :func:`_pair_moments`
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
    return pi, _det_sym(xx, xy, xz, yy, yz, zz)


@njit(cache=True, inline="always")
def _merged_alpha(s, w):
    e0, e1, e2 = _sym_eigvals(s[0], s[1], s[2], s[3], s[4], s[5])
    area = _area(np.sqrt(max(e0, 1e-18)), np.sqrt(max(e1, 1e-18)), np.sqrt(max(e2, 1e-18)))
    return min(1.0, w / max(area, 1e-30))


@njit(cache=True, inline="always")
def _guided(cost, edge, depth, i, j, pi, edge_weight, depth_power):
    """A pair's cost raised where the source image has edges (and divided by its depth)."""
    cost *= 1.0 + edge_weight * max(edge[i], edge[j])
    if depth_power != 0.0:
        cost /= max(pi * depth[i] + (1.0 - pi) * depth[j], 1e-6) ** depth_power
    return cost


def pair_costs(mu, cov, alpha, mass, base, edge, depth, nbr, edge_weight, depth_power):
    """[N, k] merge cost of each Gaussian with each of its neighbours (inf for itself).

    Args:
        mu: [N, 3] means. cov: [N, 6] covariances. alpha: [N] opacities.
        mass: [N] merge weights. base: [N, 3] base colours ``0.5 + C0 * dc``.
        edge: [N] source-image edge response in [0, 1]. depth: [N] source-camera depth.
        nbr: [N, k] neighbour indices. edge_weight: cost multiplier per unit of edge
        response. depth_power: the cost is divided by the pair's mean depth to this power.
    """
    out = np.empty(nbr.shape)
    for_ranges(
        _l2_rows, nbr.shape[0], mu, cov, alpha, mass, base, edge, depth, nbr,
        float(edge_weight), float(depth_power), out,
    )  # fmt: skip
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _l2_rows(lo, hi, mu, cov, alpha, mass, base, edge, depth, nbr, edge_weight, depth_power, out):
    k = nbr.shape[1]
    pi15 = np.pi**1.5
    m, s = np.empty(3), np.empty(6)
    for i in range(lo, hi):
        sdi = np.sqrt(
            max(_det_sym(cov[i, 0], cov[i, 1], cov[i, 2], cov[i, 3], cov[i, 4], cov[i, 5]), 0.0)
        )
        bni = base[i, 0] ** 2 + base[i, 1] ** 2 + base[i, 2] ** 2
        for c in range(k):
            j = nbr[i, c]
            if j == i or j < 0:
                out[i, c] = np.inf
                continue
            pi, w = _pair_moments(mu, cov, mass, i, j, m, s)
            pj = 1.0 - pi
            am = _merged_alpha(s, w)
            sdm = np.sqrt(max(_det_sym(s[0], s[1], s[2], s[3], s[4], s[5]), 1e-30))
            sdj = np.sqrt(
                max(_det_sym(cov[j, 0], cov[j, 1], cov[j, 2], cov[j, 3], cov[j, 4], cov[j, 5]), 0.0)
            )
            bnj = base[j, 0] ** 2 + base[j, 1] ** 2 + base[j, 2] ** 2
            bij = base[i, 0] * base[j, 0] + base[i, 1] * base[j, 1] + base[i, 2] * base[j, 2]
            bim = pi * bni + pj * bij
            bjm = pi * bij + pj * bnj
            bnm = pi * pi * bni + 2.0 * pi * pj * bij + pj * pj * bnj
            ai, aj = alpha[i], alpha[j]
            e = pi15 * (ai * ai * bni * sdi + aj * aj * bnj * sdj + am * am * bnm * sdm)
            cij = _overlap(
                sdi, sdj, cov[i, 0] + cov[j, 0], cov[i, 1] + cov[j, 1], cov[i, 2] + cov[j, 2],
                cov[i, 3] + cov[j, 3], cov[i, 4] + cov[j, 4], cov[i, 5] + cov[j, 5],
                mu[i, 0] - mu[j, 0], mu[i, 1] - mu[j, 1], mu[i, 2] - mu[j, 2],
            )  # fmt: skip
            cim = _overlap(
                sdi, sdm, cov[i, 0] + s[0], cov[i, 1] + s[1], cov[i, 2] + s[2],
                cov[i, 3] + s[3], cov[i, 4] + s[4], cov[i, 5] + s[5],
                mu[i, 0] - m[0], mu[i, 1] - m[1], mu[i, 2] - m[2],
            )  # fmt: skip
            cjm = _overlap(
                sdj, sdm, cov[j, 0] + s[0], cov[j, 1] + s[1], cov[j, 2] + s[2],
                cov[j, 3] + s[3], cov[j, 4] + s[4], cov[j, 5] + s[5],
                mu[j, 0] - m[0], mu[j, 1] - m[1], mu[j, 2] - m[2],
            )  # fmt: skip
            e += 2.0 * (ai * aj * bij * cij - ai * am * bim * cim - aj * am * bjm * cjm)
            dc2 = max(bni + bnj - 2.0 * bij, 0.0)
            cost = max(e, 0.0) + COLOR_WEIGHT * dc2
            out[i, c] = _guided(cost, edge, depth, i, j, pi, edge_weight, depth_power)


@njit(cache=True)
def _chol_inv(cov):
    """Per Gaussian: lower Cholesky factor [N, 6] (l00 l10 l11 l20 l21 l22), inverse
    covariance [N, 6] (xx xy xz yy yz zz) and log-determinant [N]."""
    n = cov.shape[0]
    chol = np.empty((n, 6))
    inv = np.empty((n, 6))
    logdet = np.empty(n)
    for i in range(n):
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
        c00, c01, c02, c11, c12, c22, det = _adjugate(a00, a01, a02, a11, a12, a22)
        det = max(det, 1e-300)
        inv[i, 0], inv[i, 1], inv[i, 2] = c00 / det, c01 / det, c02 / det
        inv[i, 3], inv[i, 4], inv[i, 5] = c11 / det, c12 / det, c22 / det
    return chol, inv, logdet


@njit(cache=True, inline="always")
def _mixture_entropy_term(mu, chol, inv, logdet, i, j, log_pi, log_pj):
    """E_{x ~ N_i}[log(pi N_i(x) + pj N_j(x))] by the 6 sigma points of N_i (exact for
    quadratics, so exact when the pair coincides).

    The sigma points are ``mu_i +- sqrt(3) L_a`` (``L_a`` the columns of N_i's Cholesky
    factor); their Mahalanobis distances under N_j expand to ``d'Pd +- 2 sqrt(3) L_a'Pd +
    3 L_a'PL_a`` with ``d = mu_i - mu_j`` and ``P`` N_j's inverse covariance, so the six
    come from one ``Pd`` and three ``PL_a``.
    """
    # Every sigma point lies at Mahalanobis distance sqrt(3) from mu_i: N_i is the same there.
    a = log_pi - 0.5 * (3.0 * np.log(2.0 * np.pi) + logdet[i] + 3.0)
    cj = log_pj - 0.5 * (3.0 * np.log(2.0 * np.pi) + logdet[j])
    p00, p01, p02 = inv[j, 0], inv[j, 1], inv[j, 2]
    p11, p12, p22 = inv[j, 3], inv[j, 4], inv[j, 5]
    d0, d1, d2 = mu[i, 0] - mu[j, 0], mu[i, 1] - mu[j, 1], mu[i, 2] - mu[j, 2]
    pd0 = p00 * d0 + p01 * d1 + p02 * d2
    pd1 = p01 * d0 + p11 * d1 + p12 * d2
    pd2 = p02 * d0 + p12 * d1 + p22 * d2
    dpd = d0 * pd0 + d1 * pd1 + d2 * pd2
    r12 = 2.0 * np.sqrt(3.0)
    # log-sum-exp of each pair of terms, the six softplus terms as one log of their product
    # (each factor in (1, 2]): one log instead of six log1p.
    acc = 0.0
    prod = 1.0
    for axis in range(3):
        if axis == 0:
            c0, c1, c2 = chol[i, 0], chol[i, 1], chol[i, 3]
        elif axis == 1:
            c0, c1, c2 = 0.0, chol[i, 2], chol[i, 4]
        else:
            c0, c1, c2 = 0.0, 0.0, chol[i, 5]
        u = c0 * pd0 + c1 * pd1 + c2 * pd2
        pl0 = p00 * c0 + p01 * c1 + p02 * c2
        pl1 = p01 * c0 + p11 * c1 + p12 * c2
        pl2 = p02 * c0 + p12 * c1 + p22 * c2
        w = c0 * pl0 + c1 * pl1 + c2 * pl2
        base = dpd + 3.0 * w
        for q in (base - r12 * u, base + r12 * u):
            b = cj - 0.5 * max(q, 0.0)
            acc += max(a, b)
            prod *= 1.0 + np.exp(-abs(a - b))
    return (acc + np.log(prod)) / 6.0


def kl_costs(mu, cov, mass, color, edge, depth, nbr, edge_weight, depth_power):
    """[N, k] merge cost: KL(pair mixture || merged Gaussian) + |colour_i - colour_j|^2.

    The merged Gaussian is the mixture's moment match, so ``E_p[-log q]`` is exactly
    ``(3 log 2 pi + log|S_m| + 3) / 2``; ``E_p[log p]`` comes from sigma points. Inf for a
    Gaussian's own index.
    """
    chol, inv, logdet = _chol_inv(cov)
    out = np.empty(nbr.shape)
    for_ranges(
        _kl_rows, nbr.shape[0], mu, cov, mass, color, edge, depth, nbr, float(edge_weight),
        float(depth_power), chol, inv, logdet, out,
    )  # fmt: skip
    for_ranges(_mirror_rows, nbr.shape[0], nbr, out)
    return out


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _kl_rows(
    lo, hi, mu, cov, mass, color, edge, depth, nbr, edge_weight, depth_power, chol, inv, logdet,
    out,
):  # fmt: skip
    """Rows ``lo..hi-1`` of :func:`kl_costs`, but the entries another row holds (symmetric)."""
    k = nbr.shape[1]
    d = color.shape[1]
    for i in range(lo, hi):
        for c in range(k):
            j = nbr[i, c]
            if j == i or j < 0:
                out[i, c] = np.inf
                continue
            if j < i and _listed(nbr, j, i):
                continue  # the cost is symmetric: filled in from j's row (_mirror_rows)
            pi, detm = _pair_share_det(mu, cov, mass, i, j)
            pi = min(max(pi, 1e-12), 1.0 - 1e-12)
            pj = 1.0 - pi
            log_pi, log_pj = np.log(pi), np.log(pj)
            detm = max(detm, 1e-300)
            neg_log_q = 0.5 * (3.0 * np.log(2.0 * np.pi) + np.log(detm) + 3.0)
            ei = _mixture_entropy_term(mu, chol, inv, logdet, i, j, log_pi, log_pj)
            ej = _mixture_entropy_term(mu, chol, inv, logdet, j, i, log_pj, log_pi)
            cost = max(pi * ei + pj * ej + neg_log_q, 0.0)
            for a in range(d):
                cost += (color[i, a] - color[j, a]) ** 2
            out[i, c] = _guided(cost, edge, depth, i, j, pi, edge_weight, depth_power)


@njit(cache=True, nogil=True, error_model="numpy")
def _mirror_rows(lo, hi, nbr, out):
    for i in range(lo, hi):
        for c in range(nbr.shape[1]):
            j = nbr[i, c]
            if 0 <= j < i and _listed(nbr, j, i):
                out[i, c] = cost_of(out, nbr, j, i)


@njit(cache=True, inline="always")
def _listed(nbr, i, j):
    """Whether j is among i's neighbours."""
    for c in range(nbr.shape[1]):
        if nbr[i, c] == j:
            return True
    return False


def greedy_pairs(cost, nbr, budget):
    """Disjoint pairs, cheapest first: [N] partner index, -1 for unpaired.

    A pair is taken when its edge is the cheapest free edge at both ends (a locally dominant
    edge; an edge from i's neighbour list counts at j too). Repeating this until nothing
    changes gives the greedy matching without a global sort of all N * k edges (Preis 1999).
    Equal costs are ordered by a pseudo-random key of the edge (:func:`_before`). When more
    pairs form than ``budget``, the cheapest ``budget`` are kept.

    Args:
        cost: [N, k] pair costs (inf: not a candidate). nbr: [N, k] neighbour indices.
        budget: the most pairs to take.
    """
    partner, pair_cost = _dominant_pairs(cost, nbr)
    lead = np.flatnonzero(partner > np.arange(len(partner)))
    if len(lead) > budget:
        drop = lead[np.argsort(pair_cost[lead], kind="stable")[budget:]]
        partner[partner[drop]] = -1
        partner[drop] = -1
    return partner


@njit(cache=True)
def _dominant_pairs(cost, nbr):
    """The locally dominant matching of :func:`greedy_pairs`, before the budget: [N]
    partners (-1: unpaired) and [N] each pair's cost at its lower index."""
    n, k = nbr.shape
    partner = np.full(n, -1, dtype=np.int64)
    best = np.full(n, -1, dtype=np.int64)
    lo = np.full(n, np.inf)
    pair_cost = np.full(n, np.inf)
    for _ in range(256):
        for i in range(n):
            best[i] = -1
            lo[i] = np.inf
            if partner[i] >= 0:
                continue
            for c in range(k):
                j = nbr[i, c]
                if j < 0 or j == i or partner[j] >= 0:
                    continue
                v = cost[i, c]
                if v < lo[i] or (v == lo[i] and best[i] >= 0 and _before(i, j, best[i])):
                    lo[i] = v
                    best[i] = j
        # Edges listed only at i compete at j as well.
        own = best.copy()
        for i in range(n):
            j = own[i]
            if j < 0:
                continue
            v = cost_of(cost, nbr, i, j)
            if v < lo[j] or (v == lo[j] and (best[j] < 0 or _before(j, i, best[j]))):
                lo[j] = v
                best[j] = i
        changed = False
        for i in range(n):
            j = best[i]
            if j > i and best[j] == i:
                partner[i] = j
                partner[j] = i
                pair_cost[i] = lo[i]
                changed = True
        if not changed:
            break
    return partner, pair_cost


@njit(cache=True, inline="always")
def _tie_key(i, j):
    """A symmetric pseudo-random 64-bit key of the edge (i, j) (splitmix64 of the pair)."""
    x = np.uint64(min(i, j)) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(max(i, j))
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return x


@njit(cache=True, inline="always")
def _before(i, j, b):
    """Whether at i the edge (i, j) goes before the equally cheap (i, b).

    By the edges' pseudo-random keys, not their indices: with equal costs everywhere (a
    file of identical Gaussians), "lower index first" orders the edges along the index,
    and only the first edge of that chain is locally dominant, so a round would form a
    single pair where random priorities form a share of all of them.
    """
    kj, kb = _tie_key(i, j), _tie_key(i, b)
    return kj < kb or (kj == kb and j < b)


@njit(cache=True, inline="always")
def cost_of(cost, nbr, i, j):
    """The cost of edge (i, j) from i's list."""
    for c in range(nbr.shape[1]):
        if nbr[i, c] == j:
            return cost[i, c]
    return np.inf


def merge_pairs(mu, cov, alpha, mass, color, edge, depth, rep, parts, partner):
    """Apply the pairing: the unpaired carry over, each pair becomes its moment match.

    Returns:
        The new ``mu, cov, alpha, mass, color, edge, depth, rep, parts`` arrays (an output
        with ``parts > 1`` is a merge).
    """
    m = int(np.count_nonzero((partner < 0) | (partner > np.arange(len(partner)))))
    out = (
        np.empty((m, 3)), np.empty((m, 6)), np.empty(m), np.empty(m),
        np.empty((m, color.shape[1])), np.empty(m), np.empty(m),
        np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64),
    )  # fmt: skip
    _merge_into(mu, cov, alpha, mass, color, edge, depth, rep, parts, partner, *out)
    return out


@njit(cache=True)
def _merge_into(
    mu, cov, alpha, mass, color, edge, depth, rep, parts, partner,
    mu2, cov2, alpha2, mass2, color2, edge2, depth2, rep2, parts2,
):  # fmt: skip
    """:func:`merge_pairs`' loop, into outputs allocated by the caller (fewer array
    implementations for numba to compile)."""
    n = mu.shape[0]
    d = color.shape[1]
    o = 0
    for i in range(n):
        j = partner[i]
        if j < 0:
            for a in range(3):
                mu2[o, a] = mu[i, a]
            for a in range(6):
                cov2[o, a] = cov[i, a]
            for c in range(d):
                color2[o, c] = color[i, c]
            alpha2[o] = alpha[i]
            mass2[o] = mass[i]
            edge2[o] = edge[i]
            depth2[o] = depth[i]
            rep2[o] = rep[i]
            parts2[o] = parts[i]
            o += 1
        elif j > i:
            pi, w = _pair_moments(mu, cov, mass, i, j, mu2[o], cov2[o])
            alpha2[o] = _merged_alpha(cov2[o], w)
            mass2[o] = w
            for c in range(d):
                color2[o, c] = pi * color[i, c] + (1.0 - pi) * color[j, c]
            edge2[o] = max(edge[i], edge[j])
            depth2[o] = pi * depth[i] + (1.0 - pi) * depth[j]
            rep2[o] = rep[i] if mass[i] >= mass[j] else rep[j]
            parts2[o] = parts[i] + parts[j]
            o += 1


def contract_neighbours(nbr, partner, mu_new, k):
    """[m, k] candidate partners of the merged set, from the pass's own neighbour lists.

    After a pass every output is one input Gaussian or a merged pair, and its neighbours are
    among the outputs its parts' neighbours went to: the lists carry over through the
    contraction instead of a new k-d tree query (most of a pass's time on a grid file).
    Where one hop gives fewer than ``k`` distinct outputs, the parts' neighbours'
    neighbours fill in. Of the candidates, the ``k`` nearest to the output's mean are kept,
    nearest first (ties: lower index); -1 pads a list that is still short.

    Args:
        nbr: [N, K] the pass's neighbour lists (-1: none). partner: [N] the pass's pairing
            (-1: unpaired), as :func:`merge_pairs` applies it. mu_new: [m, 3] the merged
            means. k: list length.
    """
    new, first, second = _contraction_map(partner, mu_new.shape[0])
    out = np.full((mu_new.shape[0], k), -1, dtype=np.int64)
    for_ranges(_contract_rows, mu_new.shape[0], nbr, new, first, second, mu_new, out)
    return out


@njit(cache=True)
def _contraction_map(partner, m):
    """Each input's output index, and each output's first and second part (-1: none), in
    :func:`merge_pairs`' output order."""
    n = partner.shape[0]
    new = np.empty(n, dtype=np.int64)
    first = np.empty(m, dtype=np.int64)
    second = np.full(m, -1, dtype=np.int64)
    o = 0
    for i in range(n):
        j = partner[i]
        if j < 0 or j > i:
            new[i] = o
            first[o] = i
            if j > i:
                new[j] = o
                second[o] = j
            o += 1
    return new, first, second


@njit(cache=True, nogil=True, error_model="numpy")
def _contract_rows(lo, hi, nbr, new, first, second, mu_new, out):
    kk = nbr.shape[1]
    k = out.shape[1]
    for q in range(lo, hi):
        cand = np.empty(2 * kk * (kk + 1), dtype=np.int64)
        dist = np.empty(2 * kk * (kk + 1))
        c = 0
        for hop in range(2):
            if hop == 1 and c >= k:
                break
            for side in range(2):
                part = first[q] if side == 0 else second[q]
                if part < 0:
                    continue
                for a in range(kk):
                    x = nbr[part, a]
                    if x < 0:
                        continue
                    for b in range(kk if hop == 1 else 1):
                        y = nbr[x, b] if hop == 1 else x
                        if y < 0:
                            continue
                        t = new[y]
                        if t == q:
                            continue
                        seen = False
                        for e in range(c):
                            if cand[e] == t:
                                seen = True
                                break
                        if seen:
                            continue
                        d0 = mu_new[t, 0] - mu_new[q, 0]
                        d1 = mu_new[t, 1] - mu_new[q, 1]
                        d2 = mu_new[t, 2] - mu_new[q, 2]
                        cand[c] = t
                        dist[c] = d0 * d0 + d1 * d1 + d2 * d2
                        c += 1
        # Partial selection sort: the k nearest of c candidates, ties to the lower index.
        for r in range(min(k, c)):
            best = r
            for e in range(r + 1, c):
                if dist[e] < dist[best] or (dist[e] == dist[best] and cand[e] < cand[best]):
                    best = e
            cand[r], cand[best] = cand[best], cand[r]
            dist[r], dist[best] = dist[best], dist[r]
            out[q, r] = cand[r]


@njit(cache=True)
def _morton_codes(mu):
    """[N] 30-bit Morton codes of the means on a 1024^3 grid over their bounding box."""
    n = mu.shape[0]
    lo = np.empty(3)
    ext = np.empty(3)
    for a in range(3):
        lo[a] = np.inf
        hi = -np.inf
        for i in range(n):
            lo[a] = min(lo[a], mu[i, a])
            hi = max(hi, mu[i, a])
        ext[a] = max(hi - lo[a], 1e-30)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        code = 0
        for a in range(3):
            q = int(min(max((mu[i, a] - lo[a]) / ext[a], 0.0), 1.0) * 1023.0)
            for b in range(10):
                code |= ((q >> b) & 1) << (3 * b + a)
        out[i] = code
    return out


def spatial_order(mu: np.ndarray) -> np.ndarray:
    """[N] int64 permutation listing the [N, 3] means along a Z-order curve (stable)."""
    return np.argsort(_morton_codes(mu), kind="stable").astype(np.int64)


def neighbour_lists(mu: np.ndarray, k: int) -> np.ndarray:
    """[N, k] int64: each of the [N, 3] means' ``k`` nearest other means, nearest first.

    A k-d tree query, unless more than ``k + 1`` means coincide exactly (a file whose
    Gaussians share one centre): a k-d tree cannot split equal points, so its query goes
    quadratic in the group's size, and its distance ties all go to the same few indices, so
    every member of the group would list the same ``k`` partners and a pass could merge
    only ``k / 2`` pairs of it. There each member lists the members next to it in the
    group (a band, which pairs nearly all of them in one pass), then the members of the
    nearest other centres (:func:`_coincident_lists`); -1 pads a list that is still short.
    """
    from pykdtree.kdtree import KDTree

    n = mu.shape[0]
    key = mu + 0.0  # -0.0 and 0.0 are the same point
    codes = _morton_codes(key)
    # merge_reduce's first pass has the means in Z-order already: no sort there.
    order = np.argsort(codes, kind="stable") if (np.diff(codes) < 0).any() else np.arange(n)
    if not _has_big_coincident_group(key, codes, order.astype(np.int64), k + 1):
        _, nbr = KDTree(mu).query(mu, k=k + 1)
        return np.ascontiguousarray(nbr[:, 1:], dtype=np.int64).reshape(n, k)
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(n).astype(np.int64)
    members = np.argsort(inverse, kind="stable").astype(np.int64)
    start = np.zeros(len(uniq) + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    if len(uniq) > 1:
        ku = min(k + 1, len(uniq))
        _, near = KDTree(uniq).query(uniq, k=ku)
        near = np.ascontiguousarray(near, dtype=np.int64).reshape(len(uniq), ku)
    else:
        near = np.zeros((1, 1), dtype=np.int64)
    out = np.full((n, k), -1, dtype=np.int64)
    _coincident_lists(inverse, members, start, near, out)
    return out


@njit(cache=True)
def _has_big_coincident_group(key, codes, order, size):
    """Whether more than ``size`` of the means ``key`` are one point: such a group shares a
    Morton code, so only the codes held by more than ``size`` means (``order`` lists the
    means by code) are looked at."""
    n = key.shape[0]
    a = 0
    while a < n:
        b = a + 1
        while b < n and codes[order[b]] == codes[order[a]]:
            b += 1
        if b - a > size:
            run = order[a:b]
            pts = key[run]
            # One lexicographic sort of the run's points: equal points end up adjacent.
            idx = np.argsort(pts[:, 2], kind="mergesort")
            idx = idx[np.argsort(pts[idx, 1], kind="mergesort")]
            idx = idx[np.argsort(pts[idx, 0], kind="mergesort")]
            same = 1
            for t in range(1, b - a):
                p, q = idx[t - 1], idx[t]
                if pts[p, 0] == pts[q, 0] and pts[p, 1] == pts[q, 1] and pts[p, 2] == pts[q, 2]:
                    same += 1
                    if same > size:
                        return True
                else:
                    same = 1
        a = b
    return False


@njit(cache=True)
def _coincident_lists(inverse, members, start, near, out):
    """:func:`neighbour_lists` where means coincide: ``inverse`` [N] each mean's distinct
    point, ``members[start[g]:start[g + 1]]`` point g's means, ``near`` [U, ku] each
    point's nearest distinct points (itself first)."""
    n, k = out.shape
    pos = np.empty(n, dtype=np.int64)
    for g in range(start.shape[0] - 1):
        for t in range(start[g], start[g + 1]):
            pos[members[t]] = t - start[g]
    for i in range(n):
        g = inverse[i]
        s = start[g + 1] - start[g]
        p = pos[i]
        want = min(k, s - 1)
        c = 0
        d = 1
        # The members either side of i in its group, nearest in the group's order first.
        while c < want:
            out[i, c] = members[start[g] + (p + d) % s]
            c += 1
            if c < want and (p - d) % s != (p + d) % s:
                out[i, c] = members[start[g] + (p - d) % s]
                c += 1
            d += 1
        for a in range(1, near.shape[1]):
            if c >= k:
                break
            h = near[g, a]
            sh = start[h + 1] - start[h]
            for t in range(min(sh, k - c)):
                out[i, c] = members[start[h] + (p + t) % sh]
                c += 1


def merge_reduce(
    gs: GaussianSet,
    m: int,
    edge: np.ndarray | None = None,
    options: MergeOptions | None = None,
    depth: np.ndarray | None = None,
) -> MergeResult:
    """Merge ``gs`` down to exactly ``m`` Gaussians.

    Args:
        gs: the dense set (finite parameters).
        m: how many to keep, ``1 <= m <= len(gs)`` (0 gives an empty set).
        edge: [N] source-image edge response at each Gaussian's pixel, in [0, 1]
            (None: no image guidance).
        options: neighbours, edge weight, pass share and depth power.
        depth: [N] source-camera depth of each Gaussian (None: 1, the cost is not
            depth-weighted).

    Returns:
        The merged set (ordered by each output's representative input index) and its
        provenance.

    Raises:
        UsageError: ``m`` outside ``0..N`` or bad options.
    """
    options = options or MergeOptions()
    n = len(gs)
    if not 0 <= m <= n:
        raise UsageError(f"cannot keep {m} of {n} Gaussians")
    if m == 0:
        empty = np.empty(0, dtype=np.int64)
        return MergeResult(gs.subset(empty), empty, empty, 0)
    with span("merge.prepare"):
        mu = np.ascontiguousarray(gs.means, dtype=np.float64)  # one layout, one compile
        cov = covariances(gs.quats, gs.log_scales)
    alpha = sigmoid(gs.opacity_logits.astype(np.float64))
    scales = np.exp(gs.log_scales.astype(np.float64))
    mass = alpha * ellipsoid_area(*np.maximum(scales, 1e-12).T) + 1e-30
    del scales
    rest = gs.sh_rest.reshape(n, -1)
    color = np.concatenate([gs.sh_dc, rest], axis=1).astype(np.float64)
    edge = np.zeros(n) if edge is None else np.asarray(edge, dtype=np.float64)
    depth = np.ones(n) if depth is None else np.abs(np.asarray(depth, dtype=np.float64))
    with span("merge.prepare"):
        # Neighbours in space become neighbours in memory: the cost kernels read each
        # Gaussian's partners' rows, which a file's own order (pixel rows, layer after
        # layer) scatters across the arrays.
        rep = spatial_order(mu)
        mu, cov, alpha, mass = mu[rep], cov[rep], alpha[rep], mass[rep]
        color, edge, depth = color[rep], edge[rep], depth[rep]
    parts = np.ones(n, dtype=np.int64)
    passes = 0
    nbr = None
    while len(mu) > m:
        cur = len(mu)
        k = min(options.neighbours, cur - 1)
        if nbr is None or nbr.shape[1] != k:
            with span("merge.knn"):
                nbr = neighbour_lists(mu, k)
        with span("merge.costs"):
            if options.cost == "kl":
                cost = kl_costs(
                    mu, cov, mass, color, edge, depth, nbr, options.edge_weight,
                    options.depth_power,
                )  # fmt: skip
            else:
                base = 0.5 + SH_C0 * color[:, :3]
                cost = pair_costs(
                    mu, cov, alpha, mass, base, edge, depth, nbr, options.edge_weight,
                    options.depth_power,
                )  # fmt: skip
        budget = min(cur - m, max(1, int(cur * options.pass_share)))
        with span("merge.matching"):
            partner = greedy_pairs(cost, nbr, budget)
        if not (partner >= 0).any():
            # Only coincident duplicates the tree returns as their own neighbours remain.
            raise UsageError(f"cannot merge {cur} Gaussians down to {m}: no mergeable pairs")
        with span("merge.apply"):
            mu, cov, alpha, mass, color, edge, depth, rep, parts = merge_pairs(
                mu, cov, alpha, mass, color, edge, depth, rep, parts, partner
            )
        if len(mu) > m:
            with span("merge.contract"):
                nbr = contract_neighbours(nbr, partner, mu, min(options.neighbours, len(mu) - 1))
        passes += 1
    order = np.argsort(rep, kind="stable")
    with span("merge.output"):
        out = _to_gaussians(gs, order, mu, cov, alpha, color, rep, parts > 1)
    return MergeResult(
        out,
        rep[order],
        parts[order],
        passes,
    )


def _to_gaussians(gs, order, mu, cov, alpha, color, rep, merged) -> GaussianSet:
    """Write the carried state back as a GaussianSet in the input's dtypes and layout."""
    rep, merged = rep[order], merged[order]
    out = gs.subset(rep)
    idx = np.flatnonzero(merged)
    if len(idx) == 0:
        return out
    vals, vecs = sym_eigh(np.ascontiguousarray(cov[order][idx]))
    dt = gs.means.dtype
    means, quats, log_scales = out.means.copy(), out.quats.copy(), out.log_scales.copy()
    logits, sh_dc, sh_rest = out.opacity_logits.copy(), out.sh_dc.copy(), out.sh_rest.copy()
    means[idx] = mu[order][idx].astype(dt)
    quats[idx] = rotmat_to_quat(vecs).astype(quats.dtype)
    # A merged spread can exceed its parts' (far-apart means): capped where its exp, the
    # scale, would overflow float32, which phgs's reader refuses as an infinite Gaussian.
    var = np.clip(vals, 1e-36, np.exp(2.0 * MAX_LOG_SCALE))
    log_scales[idx] = np.minimum(0.5 * np.log(var), MAX_LOG_SCALE).astype(log_scales.dtype)
    logits[idx] = logit(alpha[order][idx]).astype(logits.dtype)
    col = color[order][idx]
    sh_dc[idx] = col[:, :3].astype(sh_dc.dtype)
    if sh_rest.shape[1]:
        sh_rest[idx] = col[:, 3:].reshape(len(idx), -1, 3).astype(sh_rest.dtype)
    return replace(
        out,
        means=means,
        quats=quats,
        log_scales=log_scales,
        opacity_logits=logits,
        sh_dc=sh_dc,
        sh_rest=sh_rest,
    )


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
    for t in range(lo, hi):
        a = np.empty((3, 3))
        a[0, 0], a[0, 1], a[0, 2] = cov[t, 0], cov[t, 1], cov[t, 2]
        a[1, 0], a[1, 1], a[1, 2] = cov[t, 1], cov[t, 3], cov[t, 4]
        a[2, 0], a[2, 1], a[2, 2] = cov[t, 2], cov[t, 4], cov[t, 5]
        v = np.eye(3)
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
    r = rot
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    a, b, c = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    d, e, f = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    w2 = 1 + tr
    x2, y2, z2 = (1 + 2 * r[:, i, i] - tr for i in range(3))
    cand = np.stack(
        [
            np.stack([w2, a, b, c], 1),
            np.stack([a, x2, d, e], 1),
            np.stack([b, d, y2, f], 1),
            np.stack([c, e, f, z2], 1),
        ],
        axis=1,
    )
    # The candidate with the largest diagonal term (4 q_k^2) is the numerically stable one.
    q = cand[np.arange(len(r)), np.argmax(np.stack([w2, x2, y2, z2], 1), axis=1)]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q
