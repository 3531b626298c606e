"""The statistics behind ``phgs stats``, against numpy's slow references."""

from __future__ import annotations

import numpy as np
import pytest

from phgs_cli.stats import summarise


@pytest.mark.parametrize(
    "values",
    [
        np.random.default_rng(0).standard_normal(10_001).astype(np.float32),
        np.random.default_rng(1).standard_normal(10_000).astype(np.float32) ** 5,
        np.repeat(np.float32([1.0, 2.0, 2.0, 3.0]), 777),
        np.float32([5.0]),
        np.float32([3.0, -1.0]),
        np.float32([-3e38, 3e38, 0.0, 1.0]),
        np.random.default_rng(2).exponential(size=5000),
    ],
)
def test_summary_matches_numpy(values):
    s = summarise(values)
    assert s["median"] == pytest.approx(float(np.median(values)), rel=1e-6, abs=0)
    assert s["min"] == float(values.min()) and s["max"] == float(values.max())
    assert s["mean"] == pytest.approx(float(values.astype(np.float64).mean()))
    assert s["nan"] == s["inf"] == 0
    assert s["std"] == pytest.approx(float(values.astype(np.float64).std()), rel=1e-5)
    assert sum(s["histogram"]) == values.size
    if values.min() < values.max():
        ref = np.histogram(values.astype(np.float64), bins=len(s["histogram"]))[0]
        # Bucket edges are rounded to the 4096-bucket grid: allow the values near an edge.
        assert np.abs(np.array(s["histogram"]) - ref).sum() <= 0.01 * values.size + 2


def test_summary_counts_nan_and_inf_and_ignores_them():
    v = np.float32([1.0, np.nan, 2.0, np.inf, -np.inf, 4.0, np.nan])
    s = summarise(v)
    assert (s["nan"], s["inf"]) == (2, 2)
    assert (s["min"], s["median"], s["max"]) == (1.0, 2.0, 4.0)
    assert s["mean"] == pytest.approx(7.0 / 3.0)
    empty = summarise(np.float32([np.nan]))
    assert empty["median"] is None and empty["nan"] == 1
