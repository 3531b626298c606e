"""The merge's helper kernels against slow references: the neighbour-list contraction, the
batched 3x3 eigen-decomposition, the Z-order permutation and the shared pairs' costs."""

from __future__ import annotations

import numpy as np
import pytest

from phgs_cli.reduce.covariance import sym_eigh
from phgs_cli.reduce.matching import greedy_pairs
from phgs_cli.reduce.merge import merge_pairs
from phgs_cli.reduce.merge_costs import kl_costs
from phgs_cli.reduce.neighbours import contract_neighbours, spatial_order


def _pass(n=400, k=6, seed=0):
    """One merge pass on random points: neighbour lists, pairing and merged means."""
    rng = np.random.default_rng(seed)
    mu = rng.normal(size=(n, 3))
    d2 = ((mu[:, None] - mu[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    nbr = np.argsort(d2, axis=1, kind="stable")[:, :k].astype(np.int64)
    cov = np.tile([0.01, 0, 0, 0.01, 0, 0.01], (n, 1)).astype(np.float64)
    mass = rng.uniform(0.5, 1.0, n)
    color = rng.uniform(size=(n, 3))
    zeros, ones = np.zeros(n), np.ones(n)
    cost = kl_costs(mu, cov, mass, color, zeros, ones, nbr, 0.0, 0.0)
    partner = greedy_pairs(cost, nbr, n // 3)
    alpha = np.full(n, 0.5)
    rep, parts = np.arange(n, dtype=np.int64), np.ones(n, dtype=np.int64)
    merged = merge_pairs(mu, cov, alpha, mass, color, zeros, ones, rep, parts, partner)
    return nbr, partner, merged[0]


def _reference_contraction(nbr, partner, mu_new, k):
    """The same rule written out in Python: outputs of the parts' neighbours (and of their
    neighbours' neighbours where fewer than k), the k nearest, ties to the lower index."""
    n = len(partner)
    new, o = np.empty(n, dtype=np.int64), 0
    parts = []
    for i in range(n):
        j = partner[i]
        if j < 0 or j > i:
            new[i] = o
            if j > i:
                new[j] = o
            parts.append([i] if j < 0 else [i, j])
            o += 1
    out = np.full((o, k), -1, dtype=np.int64)
    for q, ps in enumerate(parts):
        one = {int(new[x]) for p in ps for x in nbr[p] if x >= 0} - {q}
        cand = one
        if len(one) < k:
            two = {int(new[y]) for p in ps for x in nbr[p] if x >= 0 for y in nbr[x] if y >= 0}
            cand = one | (two - {q})
        ranked = sorted(cand, key=lambda t: (((mu_new[t] - mu_new[q]) ** 2).sum(), t))[:k]
        out[q, : len(ranked)] = ranked
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contracted_lists_match_the_python_rule(seed):
    nbr, partner, mu_new = _pass(seed=seed)
    assert (partner >= 0).sum() > 100  # a real pass: many pairs merged
    got = contract_neighbours(nbr, partner, mu_new, 6)
    want = _reference_contraction(nbr, partner, mu_new, 6)
    np.testing.assert_array_equal(got, want)


def test_contracted_lists_never_name_the_output_itself_and_pad_with_minus_one():
    # Three points, one merged pair: the pair's only possible partner is the third point.
    nbr = np.array([[1, 2], [0, 2], [0, 1]], dtype=np.int64)
    partner = np.array([1, 0, -1], dtype=np.int64)
    mu_new = np.array([[0.0, 0, 0], [5.0, 0, 0]])
    got = contract_neighbours(nbr, partner, mu_new, 2)
    np.testing.assert_array_equal(got, [[1, -1], [0, -1]])


def test_sym_eigh_matches_numpy_on_random_and_degenerate_matrices():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(500, 3, 3))
    s = a @ a.transpose(0, 2, 1) * np.exp(rng.uniform(-12, 2, (500, 1, 1)))
    s[:5] = np.eye(3) * 1e-6  # isotropic: any rotation
    s[5:10] = np.diag([1.0, 1.0, 1e-9])  # two equal axes, one flat
    s[10] = np.diag([3.0, 2.0, 1.0])  # already diagonal
    packed = np.stack([s[:, 0, 0], s[:, 0, 1], s[:, 0, 2], s[:, 1, 1], s[:, 1, 2], s[:, 2, 2]], 1)
    vals, vecs = sym_eigh(packed)
    scale = np.abs(s).max(axis=(1, 2))
    back = vecs @ (vals[:, :, None] * vecs.transpose(0, 2, 1))
    assert (np.abs(back - s).max(axis=(1, 2)) / scale).max() < 1e-12
    np.testing.assert_allclose(
        vecs.transpose(0, 2, 1) @ vecs, np.tile(np.eye(3), (500, 1, 1)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(vecs), 1.0, atol=1e-12)
    want = np.linalg.eigvalsh(s)
    assert (np.abs(np.sort(vals, axis=1) - want).max(axis=1) / scale).max() < 1e-12


def test_spatial_order_is_a_permutation_along_the_z_curve():
    # The 8 corners of a cube: Morton order is x fastest, then y, then z.
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    shuffled = corners[[5, 2, 7, 0, 3, 6, 1, 4]]
    order = spatial_order(shuffled)
    np.testing.assert_array_equal(shuffled[order], corners)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1000, 3))
    assert sorted(spatial_order(pts).tolist()) == list(range(1000))
    # Coincident points (zero extent) keep their order.
    np.testing.assert_array_equal(spatial_order(np.zeros((5, 3))), np.arange(5))


def _tie_key(i, j):
    """matching._tie_key in Python integers (splitmix64 of the ordered pair)."""
    m = (1 << 64) - 1
    i, j = int(i), int(j)
    x = (min(i, j) * 0x9E3779B97F4A7C15 + max(i, j)) & m
    x ^= x >> 30
    x = (x * 0xBF58476D1CE4E5B9) & m
    x ^= x >> 27
    x = (x * 0x94D049BB133111EB) & m
    return x ^ (x >> 31)


def _before(i, j, b):
    kj, kb = _tie_key(i, j), _tie_key(i, b)
    return kj < kb or (kj == kb and j < b)


def _reference_rounds(cost, nbr, budget):
    """The locally dominant rule written out, every Gaussian scanned every round: each free
    one picks its cheapest free neighbour (ties by the edge's key), a pick listed only at
    its chooser competes at the chosen one too, mutual picks pair; then the cheapest
    ``budget`` pairs."""
    n, k = nbr.shape
    partner, pair_cost = [-1] * n, [np.inf] * n
    for _ in range(256):
        best, lo = [-1] * n, [np.inf] * n
        for i in range(n):
            if partner[i] >= 0:
                continue
            for c in range(k):
                j = int(nbr[i, c])
                if j < 0 or j == i or partner[j] >= 0:
                    continue
                v = cost[i, c]
                if v < lo[i] or (v == lo[i] and best[i] >= 0 and _before(i, j, best[i])):
                    lo[i], best[i] = v, j
        for i, j in enumerate(list(best)):
            if j < 0:
                continue
            v = cost[i, list(nbr[i]).index(j)]
            if v < lo[j] or (v == lo[j] and (best[j] < 0 or _before(j, i, best[j]))):
                lo[j], best[j] = v, i
        pairs = [(i, best[i]) for i in range(n) if best[i] > i and best[best[i]] == i]
        for i, j in pairs:
            partner[i], partner[j], pair_cost[i] = j, i, lo[i]
        if not pairs:
            break
    lead = [i for i in range(n) if partner[i] > i]
    for i in sorted(lead, key=lambda i: pair_cost[i])[budget:]:
        partner[partner[i]] = partner[i] = -1
    return np.array(partner)


def _reference_greedy(cost, nbr, budget):
    """The greedy matching written out: every listed edge once, cheapest first (ties by the
    edge's pseudo-random key), taken when both ends are free; then the cheapest ``budget``
    pairs (ties by their lower index)."""
    edges = {}
    for i in range(len(nbr)):
        for c, j in enumerate(nbr[i]):
            if j >= 0 and j != i:
                edges[(min(i, j), max(i, j))] = cost[i, c]
    partner = np.full(len(nbr), -1)
    taken = []
    for (i, j), v in sorted(edges.items(), key=lambda e: (e[1], _tie_key(*e[0]))):
        if partner[i] < 0 and partner[j] < 0 and np.isfinite(v):
            partner[i], partner[j] = j, i
            taken.append((v, i, j))
    for _, i, j in sorted(taken, key=lambda t: (t[0], t[1]))[budget:]:  # ties: lower index
        partner[i] = partner[j] = -1
    return partner


def _random_lists(seed, n=300, k=5, symmetric=False):
    """k-NN lists (some shortened, or made symmetric) and symmetric costs with many ties."""
    rng = np.random.default_rng(seed)
    mu = rng.normal(size=(n, 3))
    d2 = ((mu[:, None] - mu[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    nbr = np.argsort(d2, axis=1, kind="stable")[:, :k].astype(np.int64)
    nbr[rng.random((n, k)) < 0.05] = -1  # short lists, as a contraction leaves them
    if symmetric:  # every edge listed at both ends
        sets = [set(r[r >= 0].tolist()) for r in nbr]
        for i, s in enumerate(list(sets)):
            for j in s:
                sets[j].add(i)
        width = max(len(s) for s in sets)
        nbr = np.full((n, width), -1, dtype=np.int64)
        for i, s in enumerate(sets):
            nbr[i, : len(s)] = sorted(s)
    w = rng.integers(0, 6, (n, n)).astype(np.float64)
    w[rng.random((n, n)) < 0.02] = np.inf
    w = np.minimum(w, w.T)
    cost = np.where(nbr >= 0, w[np.arange(n)[:, None], nbr], np.inf)
    return cost, nbr


@pytest.mark.parametrize("symmetric", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_the_matching_follows_its_rule_round_by_round(seed, symmetric):
    # The costs are symmetric: skipping the competition of edges listed at both ends
    # (symmetric=True) must leave every round as it is.
    cost, nbr = _random_lists(seed)
    for budget in (len(nbr), len(nbr) // 4):
        got = greedy_pairs(cost, nbr, budget, symmetric=symmetric)
        np.testing.assert_array_equal(got, _reference_rounds(cost, nbr, budget))


@pytest.mark.parametrize("seed", range(3))
def test_with_lists_on_both_ends_the_matching_is_the_greedy_matching(seed):
    cost, nbr = _random_lists(seed, symmetric=True)
    for budget in (len(nbr), len(nbr) // 4):
        got = greedy_pairs(cost, nbr, budget)
        np.testing.assert_array_equal(got, _reference_greedy(cost, nbr, budget))


@pytest.mark.parametrize("seed", [0, 1])
def test_every_listed_pair_gets_its_own_cost_written_once_for_both_rows(seed):
    # k-NN lists are one-sided in places; short lists, repeats and self entries on top. Each
    # entry must hold its pair's cost as the pair alone gives it (the rows that share a pair
    # get it from the lower row, the same value in both), and inf for itself or none.
    rng = np.random.default_rng(seed)
    n, k = 120, 5
    mu = rng.normal(size=(n, 3))
    d2 = ((mu[:, None] - mu[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    nbr = np.argsort(d2, axis=1, kind="stable")[:, :k].astype(np.int64)
    nbr[rng.random((n, k)) < 0.05] = -1
    nbr[3, 4] = nbr[3, 0]  # a repeat
    nbr[7, 2] = 7  # itself
    s = rng.uniform(0.05, 0.3, (n, 3))
    cov = np.zeros((n, 6))
    cov[:, 0], cov[:, 3], cov[:, 5] = s[:, 0] ** 2, s[:, 1] ** 2, s[:, 2] ** 2
    cov[:, 1] = 0.3 * s[:, 0] * s[:, 1]
    mass = rng.uniform(0.1, 1.0, n)
    color = rng.uniform(size=(n, 3))
    edge, depth = rng.uniform(size=n), rng.uniform(1, 3, n)
    got = kl_costs(mu, cov, mass, color, edge, depth, nbr, 4.0, 1.0)
    for i in range(n):
        for c in range(k):
            j = nbr[i, c]
            if j < 0 or j == i:
                assert got[i, c] == np.inf
                continue
            lo, hi = min(i, j), max(i, j)
            two = [lo, hi]
            alone = kl_costs(mu[two], cov[two], mass[two], color[two], edge[two], depth[two],
                             np.array([[1], [0]]), 4.0, 1.0)  # fmt: skip
            assert got[i, c] == pytest.approx(alone[0, 0], rel=1e-9), (i, c)
            if i in nbr[j]:
                assert got[i, c] == got[j, list(nbr[j]).index(i)]
