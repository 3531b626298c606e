"""Reduction by merging: neighbouring Gaussians become one moment-matched Gaussian.

Deleting a Gaussian leaves its footprint uncovered; merging it into a neighbour keeps the
coverage (a 2-per-pixel backbone grid is full of near-duplicates). The reduction works in
passes until exactly ``m`` remain:

1. candidate pairs: each Gaussian and its ``k`` nearest centres in 3D (a k-d tree on the
   first pass, so any file works, grid-ordered or not; later passes carry the lists through
   the merges): :mod:`phgs_cli.reduce.neighbours`;
2. the cost of merging each pair, ``MergeOptions.cost``: by default how far the merged
   Gaussian is from the pair's mixture as densities (KL) plus their colour difference;
   ``"l2"``: the squared L2 distance between the emitted fields, as splat-transform's
   decimator scores it. Either is scaled up where the source image has edges, so flat
   regions merge first and detail stays: :mod:`phgs_cli.reduce.merge_costs`;
3. the cheapest disjoint pairs are merged (at most ``pass_share`` of the set per pass):
   :mod:`phgs_cli.reduce.matching`, then :func:`merge_pairs`.

The Gaussians are put in Z-order first (:func:`phgs_cli.reduce.neighbours.spatial_order`),
so that a Gaussian's candidates lie near it in memory too.

A merge is the weighted moment match of Runnalls (2007) with weights ``w_i = alpha_i *
area_i`` (opacity times ellipsoid surface area, the splat's "ink"): ``mu = sum w_i mu_i / w``,
``Sigma = sum w_i (Sigma_i + d_i d_i^T) / w``, colour and SH weighted the same way, and the
opacity ``min(1, w / area(Sigma))`` so the merged splat carries the ink its parts did
(:mod:`phgs_cli.reduce.covariance`). Covariances are carried through the passes;
quaternions and log-scales are recomputed only for Gaussians that were merged, so an
untouched Gaussian is written bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import MAX_LOG_SCALE, SH_C0, GaussianSet, logit, sigmoid
from phgs_cli.parallel import for_ranges
from phgs_cli.profiling import span
from phgs_cli.reduce.covariance import (
    covariances,
    ellipsoid_area,
    merged_alpha,
    pair_moments,
    rotmat_to_quat,
    sym_eigh,
)
from phgs_cli.reduce.matching import greedy_pairs
from phgs_cli.reduce.merge_costs import kl_costs, l2_costs
from phgs_cli.reduce.merge_options import MergeOptions, pass_budget, pass_neighbours
from phgs_cli.reduce.neighbours import contract_neighbours, neighbour_lists, spatial_order

__all__ = ["MergeOptions", "MergeResult", "merge_pairs", "merge_reduce"]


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
        options: neighbours, edge weight, pass share, depth power and cost.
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
        # np.take copies whole rows; fancy indexing copies element by element.
        mu, cov, alpha, mass, color, edge, depth = (
            np.take(a, rep, axis=0) for a in (mu, cov, alpha, mass, color, edge, depth)
        )
    parts = np.ones(n, dtype=np.int64)
    passes = 0
    nbr = None  # after the first pass, the contraction's lists at pass_neighbours' width
    while len(mu) > m:
        cur = len(mu)
        if nbr is None:
            with span("merge.knn"):
                nbr = neighbour_lists(mu, min(options.neighbours, cur - 1))
        with span("merge.costs"):
            if options.cost == "kl":
                cost = kl_costs(
                    mu, cov, mass, color, edge, depth, nbr, options.edge_weight,
                    options.depth_power,
                )  # fmt: skip
            else:
                base = 0.5 + SH_C0 * color[:, :3]
                cost = l2_costs(
                    mu, cov, alpha, mass, base, edge, depth, nbr, options.edge_weight,
                    options.depth_power,
                )  # fmt: skip
        budget = pass_budget(options, cur, m)
        with span("merge.matching"):
            partner = greedy_pairs(cost, nbr, budget, symmetric=options.cost == "kl")
        merges = int((partner >= 0).sum()) // 2
        if merges == 0:
            # Only coincident duplicates the tree returns as their own neighbours remain.
            raise UsageError(f"cannot merge {cur} Gaussians down to {m}: no mergeable pairs")
        # The costs are spent, and after the last pass so are the lists: freed before the
        # merged arrays are made, they are not part of the merge's peak.
        del cost
        if cur - merges <= m:
            nbr = None
        with span("merge.apply"):
            mu, cov, alpha, mass, color, edge, depth, rep, parts = merge_pairs(
                mu, cov, alpha, mass, color, edge, depth, rep, parts, partner
            )
        if len(mu) > m:
            with span("merge.contract"):
                nbr = contract_neighbours(nbr, partner, mu, pass_neighbours(options, len(mu), m))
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


def merge_pairs(mu, cov, alpha, mass, color, edge, depth, rep, parts, partner):
    """Apply the pairing: the unpaired carry over, each pair becomes its moment match.

    Returns:
        The new ``mu, cov, alpha, mass, color, edge, depth, rep, parts`` arrays (an output
        with ``parts > 1`` is a merge).
    """
    # Each output's row: an unpaired Gaussian or a pair's lower index, in input order.
    slot = np.cumsum((partner < 0) | (partner > np.arange(len(partner)))) - 1
    m = int(slot[-1]) + 1 if len(slot) else 0
    out = (
        np.empty((m, 3)), np.empty((m, 6)), np.empty(m), np.empty(m),
        np.empty((m, color.shape[1])), np.empty(m), np.empty(m),
        np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64),
    )  # fmt: skip
    for_ranges(_merge_into, len(partner), mu, cov, alpha, mass, color, edge, depth, rep, parts,
               partner, slot, *out)  # fmt: skip
    return out


@njit(cache=True, nogil=True)
def _merge_into(
    lo, hi, mu, cov, alpha, mass, color, edge, depth, rep, parts, partner, slot,
    mu2, cov2, alpha2, mass2, color2, edge2, depth2, rep2, parts2,
):  # fmt: skip
    """:func:`merge_pairs`' loop over inputs [lo, hi), into outputs allocated by the caller
    (fewer array implementations for numba to compile) at the rows ``slot`` gives."""
    d = color.shape[1]
    for i in range(lo, hi):
        j = partner[i]
        o = slot[i]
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
        elif j > i:
            pi, w = pair_moments(mu, cov, mass, i, j, mu2[o], cov2[o])
            alpha2[o] = merged_alpha(cov2[o], w)
            mass2[o] = w
            for c in range(d):
                color2[o, c] = pi * color[i, c] + (1.0 - pi) * color[j, c]
            edge2[o] = max(edge[i], edge[j])
            depth2[o] = pi * depth[i] + (1.0 - pi) * depth[j]
            rep2[o] = rep[i] if mass[i] >= mass[j] else rep[j]
            parts2[o] = parts[i] + parts[j]


def _to_gaussians(gs, order, mu, cov, alpha, color, rep, merged) -> GaussianSet:
    """Write the carried state back as a GaussianSet in the input's dtypes and layout."""
    rep, merged = rep[order], merged[order]
    # subset's arrays are its own (fancy indexing copies): the merged rows go straight in.
    out = gs.subset(rep)
    idx = np.flatnonzero(merged)
    if len(idx) == 0:
        return out
    rows = order[idx]  # the merged outputs' rows in the carried state
    vals, vecs = sym_eigh(np.ascontiguousarray(cov[rows]))
    dt = gs.means.dtype
    means, quats, log_scales = out.means, out.quats, out.log_scales
    logits, sh_dc, sh_rest = out.opacity_logits, out.sh_dc, out.sh_rest
    means[idx] = mu[rows].astype(dt)
    quats[idx] = rotmat_to_quat(vecs).astype(quats.dtype)
    # A merged spread can exceed its parts' (far-apart means): capped where its exp, the
    # scale, would overflow float32, which phgs's reader refuses as an infinite Gaussian.
    var = np.clip(vals, 1e-36, np.exp(2.0 * MAX_LOG_SCALE))
    log_scales[idx] = np.minimum(0.5 * np.log(var), MAX_LOG_SCALE).astype(log_scales.dtype)
    logits[idx] = logit(alpha[rows]).astype(logits.dtype)
    col = color[rows]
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


# The compiled kernels, the merge step's first (a cache probe in phgs_cli.warmup); also for
# compile counts in the tests.
KERNELS = (_merge_into,)
