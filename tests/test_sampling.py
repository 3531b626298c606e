"""Weighted sampling without replacement and keep counts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from phgs_cli.errors import UsageError
from phgs_cli.reduce.sampling import keep_count, stratified_uniform_sample, weighted_sample


def exact_inclusion(w: np.ndarray, m: int) -> np.ndarray:
    """Inclusion probabilities of successive sampling, by enumerating every ordered draw."""
    n = len(w)
    p = np.zeros(n)
    for seq in itertools.permutations(range(n), m):
        prob, left = 1.0, w.sum()
        for i in seq:
            prob *= w[i] / left
            left -= w[i]
        p[list(seq)] += prob
    return p


@pytest.mark.parametrize("m", [1, 2, 3])
def test_inclusion_frequencies_follow_the_weights(m):
    w = np.array([0.1, 0.5, 1.0, 2.0, 4.0])
    trials = 20000
    hits = np.zeros(len(w))
    for seed in range(trials):
        hits[weighted_sample(w, m, seed)] += 1
    freq = hits / trials
    expected = exact_inclusion(w, m)
    assert expected.sum() == pytest.approx(m)
    se = np.sqrt(expected * (1 - expected) / trials)
    assert np.all(np.abs(freq - expected) < 5 * se + 1e-9), (freq, expected)


def test_counts_no_duplicates_sorted_and_seeded():
    w = np.random.default_rng(0).random(10_000)
    a = weighted_sample(w, 2500, seed=7)
    assert len(a) == 2500 and len(np.unique(a)) == 2500
    assert np.all(np.diff(a) > 0)
    np.testing.assert_array_equal(a, weighted_sample(w, 2500, seed=7))
    assert not np.array_equal(a, weighted_sample(w, 2500, seed=8))
    np.testing.assert_array_equal(weighted_sample(w, 10_000, seed=1), np.arange(10_000))


def test_zero_weights_come_last_and_uniformly():
    w = np.array([0, 0, 0, 1.0, 1.0])
    for seed in range(50):
        got = weighted_sample(w, 2, seed)
        np.testing.assert_array_equal(got, [3, 4])
    counts = np.zeros(5)
    for seed in range(3000):
        counts[weighted_sample(w, 3, seed)] += 1
    assert counts[3] == counts[4] == 3000
    np.testing.assert_allclose(counts[:3] / 3000, 1 / 3, atol=0.05)


def test_bad_weights_refused():
    with pytest.raises(ValueError):
        weighted_sample(np.array([1.0, np.nan]), 1)
    with pytest.raises(ValueError):
        weighted_sample(np.array([1.0, -1.0]), 1)
    with pytest.raises(ValueError):
        weighted_sample(np.array([1.0]), 2)


def test_stratified_sample_takes_exact_counts_per_group():
    groups = np.array([0] * 10 + [1] * 6 + [2] * 4)
    got = stratified_uniform_sample(groups, {0: 3, 1: 6, 2: 0}, seed=3)
    assert np.bincount(groups[got], minlength=3).tolist() == [3, 6, 0]
    assert len(np.unique(got)) == 9


def test_keep_count_rules():
    assert keep_count(100, keep=0.29) == 29  # not 28 from 0.29 * 100 = 28.999...
    assert keep_count(7, keep=0.5) == 3  # floor
    assert keep_count(286_720, keep=0.25) == 71_680
    assert keep_count(10, keep=1.0) == 10
    assert keep_count(10, count=50) == 10
    # A budget is handed to ``fits`` in bytes of the decimal typed; the count is capped at N.
    asked = []
    assert keep_count(10**6, max_mb=0.3, fits=lambda b: asked.append(b) or 10869) == 10869
    assert asked == [300_000]
    assert keep_count(50, max_mb=4.35, fits=lambda b: b // 92) == 50
    assert keep_count(10**6, max_mb=4.35, fits=lambda b: b // 92) == 4_350_000 // 92
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(UsageError, match="--max-mb must be positive"):
            keep_count(10, max_mb=bad, fits=lambda b: 1)
    for bad in (0.0, -0.1, 1.0001, float("nan")):
        with pytest.raises(UsageError, match="keep ratio must be in"):
            keep_count(10, keep=bad)
    with pytest.raises(UsageError, match="keeps 0 of 10"):
        keep_count(10, keep=0.05)
    with pytest.raises(UsageError, match="only one"):
        keep_count(10, keep=0.5, count=3)
