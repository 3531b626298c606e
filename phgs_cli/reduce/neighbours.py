"""The merge's candidate partners: k-NN lists, coincident groups, their contraction through a
pass, and the Z-order the Gaussians are put in."""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges
from phgs_cli.sorting import argsort_u32


@njit(cache=True, inline="always")
def cost_of(cost, nbr, i, j):
    """The cost of edge (i, j) from i's list."""
    for c in range(nbr.shape[1]):
        if nbr[i, c] == j:
            return cost[i, c]
    return np.inf


@njit(cache=True, inline="always")
def listed(nbr, i, j):
    """Whether j is among i's neighbours."""
    for c in range(nbr.shape[1]):
        if nbr[i, c] == j:
            return True
    return False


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
    codes = morton_codes(key)
    # merge_reduce's first pass has the means in Z-order already: no sort there.
    order = argsort_u32(codes.astype(np.uint32)) if (np.diff(codes) < 0).any() else np.arange(n)
    # Squared distances: the same neighbours in the same order, without pykdtree's square
    # root of every distance.
    if not has_coincident_group(key, codes, order.astype(np.int64), k + 1):
        _, nbr = KDTree(mu).query(mu, k=k + 1, sqr_dists=True)
        return np.ascontiguousarray(nbr[:, 1:], dtype=np.int64).reshape(n, k)
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(n).astype(np.int64)
    members = np.argsort(inverse, kind="stable").astype(np.int64)
    start = np.zeros(len(uniq) + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    if len(uniq) > 1:
        ku = min(k + 1, len(uniq))
        _, near = KDTree(uniq).query(uniq, k=ku, sqr_dists=True)
        near = np.ascontiguousarray(near, dtype=np.int64).reshape(len(uniq), ku)
    else:
        near = np.zeros((1, 1), dtype=np.int64)
    out = np.full((n, k), -1, dtype=np.int64)
    _coincident_lists(inverse, members, start, near, out)
    return out


def has_coincident_group(key, codes, order, size) -> bool:
    """Whether more than ``size`` of the means ``key`` are one point: such a group shares a
    Morton code, so only the codes held by more than ``size`` means (``order`` lists the
    means by code) are looked at."""
    for a, b in zip(*_long_code_runs(codes, order, size), strict=True):
        _, counts = np.unique(key[order[a:b]], axis=0, return_counts=True)
        if counts.max() > size:
            return True
    return False


@njit(cache=True)
def _long_code_runs(codes, order, size):
    """Starts and ends (in ``order``) of the runs of one Morton code longer than ``size``.

    A loop and no sort: numba compiles its own sorts slowly, and every first run pays that.
    """
    n = order.shape[0]
    bounds = np.empty((n // (size + 1) + 1, 2), np.int64)  # at most that many long runs
    m = 0
    a = 0
    while a < n:
        b = a + 1
        while b < n and codes[order[b]] == codes[order[a]]:
            b += 1
        if b - a > size:
            bounds[m, 0] = a
            bounds[m, 1] = b
            m += 1
        a = b
    return bounds[:m, 0].copy(), bounds[:m, 1].copy()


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


@njit(cache=True)
def morton_codes(mu):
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
    return argsort_u32(morton_codes(mu).astype(np.uint32)).astype(np.int64)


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
    second = np.empty(m, dtype=np.int64)
    second[:] = -1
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
    # One scratch set for the range (allocated per row, they cost a share of the pass).
    cand = np.empty(2 * kk * (kk + 1), dtype=np.int64)
    dist = np.empty(2 * kk * (kk + 1))
    # The candidates seen for row q: an open-addressing set whose slots are live where
    # ``stamp`` holds q, so no row clears it. A second hop lists up to 2 kk^2 outputs, most
    # of them repeats; a scan of the distinct ones for each made the contraction quadratic.
    size = 16
    while size < 4 * cand.shape[0]:
        size *= 2
    keys = np.empty(size, dtype=np.int64)
    stamp = np.full(size, -1, dtype=np.int64)
    mask = size - 1
    for q in range(lo, hi):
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
                        h = (t * 2654435761) & mask
                        seen = False
                        while stamp[h] == q:
                            if keys[h] == t:
                                seen = True
                                break
                            h = (h + 1) & mask
                        if seen:
                            continue
                        stamp[h] = q
                        keys[h] = t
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


# The compiled kernels, the contraction's row kernel first (the cache probe in
# phgs_cli.warmup); also for compile counts in the tests.
KERNELS = (
    _contract_rows,
    _contraction_map,
    morton_codes,
    _long_code_runs,
    _coincident_lists,
)
