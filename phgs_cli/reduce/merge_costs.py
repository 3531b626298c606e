"""The merge's cost of each candidate pair: :func:`kl_costs` (the default) and :func:`l2_costs`.

``MergeOptions(cost="kl")``: how far the pair's moment match is from the pair's mixture as
densities (KL divergence, scale-free) plus the squared difference of their colour and SH
coefficients. ``MergeOptions(cost="l2")``: the squared L2 distance between the emitted fields,
as splat-transform's decimator scores it (grows with splat size), plus a small colour term.
Both are raised where the source image has edges and may be divided by the pair's depth.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges
from phgs_cli.reduce.covariance import (
    adjugate,
    chol_inv,
    det_sym,
    merged_alpha,
    pair_moments,
    pair_share_det,
)
from phgs_cli.reduce.neighbours import listed

# splat-transform's colour weight (4 pi 1e-6 in base-colour space): keeps light and dark
# splats from merging colour-blind where the field term is tiny.
COLOR_WEIGHT = 4.0 * np.pi * 1e-6
# fastmath without nnan / ninf: the cost kernels store inf for a Gaussian's own index.
_FAST = {"contract", "arcp", "nsz", "reassoc", "afn"}


@njit(cache=True, inline="always")
def _overlap(sd_a, sd_b, xx, xy, xz, yy, yz, zz, dx, dy, dz):
    """<G_a, G_b> of two unnormalised Gaussians, given sqrt|S_a|, sqrt|S_b|, S_a + S_b, d."""
    c00, c01, c02, c11, c12, c22, det = adjugate(xx, xy, xz, yy, yz, zz)
    det = max(det, 1e-30)
    quad = (
        c00 * dx * dx + c11 * dy * dy + c22 * dz * dz
        + 2.0 * (c01 * dx * dy + c02 * dx * dz + c12 * dy * dz)
    ) / det  # fmt: skip
    return (2.0 * np.pi) ** 1.5 * sd_a * sd_b / np.sqrt(det) * np.exp(-0.5 * quad)


@njit(cache=True, inline="always")
def _guided(cost, edge, depth, i, j, pi, edge_weight, depth_power):
    """A pair's cost raised where the source image has edges (and divided by its depth)."""
    cost *= 1.0 + edge_weight * max(edge[i], edge[j])
    if depth_power != 0.0:
        cost /= max(pi * depth[i] + (1.0 - pi) * depth[j], 1e-6) ** depth_power
    return cost


def l2_costs(mu, cov, alpha, mass, base, edge, depth, nbr, edge_weight, depth_power):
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
            max(det_sym(cov[i, 0], cov[i, 1], cov[i, 2], cov[i, 3], cov[i, 4], cov[i, 5]), 0.0)
        )
        bni = base[i, 0] ** 2 + base[i, 1] ** 2 + base[i, 2] ** 2
        for c in range(k):
            j = nbr[i, c]
            if j == i or j < 0:
                out[i, c] = np.inf
                continue
            pi, w = pair_moments(mu, cov, mass, i, j, m, s)
            pj = 1.0 - pi
            am = merged_alpha(s, w)
            sdm = np.sqrt(max(det_sym(s[0], s[1], s[2], s[3], s[4], s[5]), 1e-30))
            sdj = np.sqrt(
                max(det_sym(cov[j, 0], cov[j, 1], cov[j, 2], cov[j, 3], cov[j, 4], cov[j, 5]), 0.0)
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
    chol, inv, logdet = chol_inv(cov)
    out = np.empty(nbr.shape)
    for_ranges(
        _kl_rows, nbr.shape[0], mu, cov, mass, color, edge, depth, nbr, float(edge_weight),
        float(depth_power), chol, inv, logdet, out,
    )  # fmt: skip
    return out


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _kl_rows(
    lo, hi, mu, cov, mass, color, edge, depth, nbr, edge_weight, depth_power, chol, inv, logdet,
    out,
):  # fmt: skip
    """Rows ``lo..hi-1`` of :func:`kl_costs`; a pair both rows list is computed by its lower
    row, which writes the cost into the higher row's entries too (it is symmetric). Each
    entry has one writer: the higher row skips the entries it is given."""
    k = nbr.shape[1]
    d = color.shape[1]
    for i in range(lo, hi):
        for c in range(k):
            j = nbr[i, c]
            if j == i or j < 0:
                out[i, c] = np.inf
                continue
            if j < i and listed(nbr, j, i):
                continue  # the cost is symmetric: j's row writes it here
            pi, detm = pair_share_det(mu, cov, mass, i, j)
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
            cost = _guided(cost, edge, depth, i, j, pi, edge_weight, depth_power)
            out[i, c] = cost
            if j > i:
                for b in range(k):
                    if nbr[j, b] == i:
                        out[j, b] = cost


# The compiled kernels, the default cost's row kernel first (the merge's cache probe in
# phgs_cli.warmup); also for compile counts in the tests.
KERNELS = (_kl_rows, _l2_rows)
