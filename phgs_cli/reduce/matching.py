"""The merge's pairing: disjoint pairs, cheapest first, from the pair costs."""

from __future__ import annotations

import numpy as np
from numba import njit

from phgs_cli.parallel import for_ranges
from phgs_cli.reduce.neighbours import cost_of, listed


def greedy_pairs(cost, nbr, budget, symmetric=False):
    """Disjoint pairs, cheapest first: [N] partner index, -1 for unpaired.

    A pair is taken when its edge is the cheapest free edge at both ends (a locally dominant
    edge; an edge only i lists counts at j too when it is i's cheapest). Repeating this until
    nothing changes gives the greedy matching where every edge is listed at both ends, without
    a global sort of all N * k edges (Preis 1999).
    Equal costs are ordered by a pseudo-random key of the edge (:func:`_before`). When more
    pairs form than ``budget``, the cheapest ``budget`` are kept.

    Args:
        cost: [N, k] pair costs (inf: not a candidate). nbr: [N, k] neighbour indices.
        budget: the most pairs to take.
        symmetric: whether an edge listed at both ends has the same cost at both (the
            default merge cost's are): its end that is not a Gaussian's choice has seen it
            already, so it need not compete there.
    """
    partner, pair_cost = _dominant_pairs(cost, nbr, symmetric)
    lead = np.flatnonzero(partner > np.arange(len(partner)))
    if len(lead) > budget:
        drop = lead[np.argsort(pair_cost[lead], kind="stable")[budget:]]
        partner[partner[drop]] = -1
        partner[drop] = -1
    return partner


def _dominant_pairs(cost, nbr, symmetric=False):
    """The locally dominant matching of :func:`greedy_pairs`, before the budget: [N]
    partners (-1: unpaired) and [N] each pair's cost at its lower index.

    Each round visits only the Gaussians still unpaired (ascending), their cheapest free edges
    found in parallel: an edge's place in the round depends on nothing else, and the edges
    that compete at the other end are taken cheapest first whatever their order, so the
    pairs are those of a round over every Gaussian.
    """
    n = nbr.shape[0]
    partner = np.full(n, -1, dtype=np.int64)
    best = np.full(n, -1, dtype=np.int64)
    lo = np.full(n, np.inf)
    pair_cost = np.full(n, np.inf)
    own = np.empty(n, dtype=np.int64)
    active = np.arange(n, dtype=np.int64)
    for _ in range(256):
        for_ranges(_cheapest_free, len(active), active, cost, nbr, partner, best, lo, own,
                   symmetric)  # fmt: skip
        _compete(active, own, cost, nbr, best, lo)
        for_ranges(_pair_mutual, len(active), active, best, lo, partner, pair_cost)
        still = partner[active] < 0
        if still.all():
            break
        active = active[still]
    return partner, pair_cost


@njit(cache=True, nogil=True)
def _cheapest_free(a0, a1, active, cost, nbr, partner, best, lo, own, symmetric):
    """Entries [a0, a1) of ``active``: each one's cheapest edge to an unpaired Gaussian, and
    into ``own[a]`` that choice where it competes at its other end (-1: none, or listed
    there too with ``symmetric`` costs)."""
    k = nbr.shape[1]
    for a in range(a0, a1):
        i = active[a]
        best[i] = -1
        lo[i] = np.inf
        for c in range(k):
            j = nbr[i, c]
            if j < 0 or j == i or partner[j] >= 0:
                continue
            v = cost[i, c]
            if v < lo[i] or (v == lo[i] and best[i] >= 0 and _before(i, j, best[i])):
                lo[i] = v
                best[i] = j
        j = best[i]
        own[a] = -1 if j < 0 or (symmetric and listed(nbr, j, i)) else j


@njit(cache=True)
def _compete(active, own, cost, nbr, best, lo):
    """Edges listed only at i compete at j as well (``own``: each active one's choice, as
    :func:`_cheapest_free` leaves it)."""
    for a in range(active.shape[0]):
        i = active[a]
        j = own[a]
        if j < 0:
            continue
        v = cost_of(cost, nbr, i, j)
        if v < lo[j] or (v == lo[j] and (best[j] < 0 or _before(j, i, best[j]))):
            lo[j] = v
            best[j] = i


@njit(cache=True, nogil=True)
def _pair_mutual(a0, a1, active, best, lo, partner, pair_cost):
    """Entries [a0, a1) of ``active``: pair each one with its choice where that choice is
    mutual, from the lower index (each Gaussian is the choice of at most one, so the writes
    are disjoint)."""
    for a in range(a0, a1):
        i = active[a]
        j = best[i]
        if j > i and best[j] == i:
            partner[i] = j
            partner[j] = i
            pair_cost[i] = lo[i]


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


# The compiled kernels, for compile counts (tests).
KERNELS = (_cheapest_free, _compete, _pair_mutual)
