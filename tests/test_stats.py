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


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_file_stats_match_numpy_on_the_set(tmp_path, fmt):
    from helpers import random_gaussians

    from phgs_cli.gaussians import sigmoid
    from phgs_cli.io.ply import read_ply, write_gaussians
    from phgs_cli.stats import file_stats, param_block

    gs = random_gaussians(3001, k=3, seed=4, normals=True)
    path = tmp_path / "g.ply"
    write_gaussians(gs, path, format=fmt)
    doc = file_stats(path)["parameters"]
    refs = {
        "x": gs.means[:, 0],
        "opacity": sigmoid(gs.opacity_logits.astype(np.float64)),
        "scale_2": np.exp(gs.log_scales[:, 2].astype(np.float64)),
        "f_dc_1": gs.sh_dc[:, 1],
        "rot_3": gs.quats[:, 3],
        "f_rest": gs.sh_rest.reshape(-1),
    }
    for name, ref in refs.items():
        s = doc[name]
        assert s["median"] == pytest.approx(np.median(ref), rel=1e-6), name
        assert s["mean"] == pytest.approx(ref.mean(), rel=1e-5, abs=1e-7), name
        assert (s["min"], s["max"]) == pytest.approx((ref.min(), ref.max()), rel=1e-6), name
        assert s["std"] == pytest.approx(ref.std(), rel=1e-5), name
        hist = np.histogram(ref, bins=len(s["histogram"]))[0]
        assert np.abs(np.array(s["histogram"]) - hist).sum() <= 2, name

    # The record-matrix fast path and the per-column path build the same block.
    header = read_ply(path)
    fast = param_block(gs, header.element("vertex"))
    slow = param_block(gs, None)
    np.testing.assert_array_equal(np.stack(fast[0]), np.stack(slow[0]))
    np.testing.assert_array_equal(fast[1], slow[1])
    assert fast[2] and slow[2]


def test_file_stats_count_invalid_gaussians(tmp_path):
    from helpers import random_gaussians

    from phgs_cli.io.ply import write_gaussians
    from phgs_cli.stats import file_stats

    gs = random_gaussians(500, k=0, seed=5)
    gs.log_scales[7, 1] = np.inf
    gs.quats[9, 0] = np.nan
    gs.quats[7, 2] = np.nan  # a second bad value in an already bad row
    write_gaussians(gs, tmp_path / "bad.ply")
    doc = file_stats(tmp_path / "bad.ply")
    assert doc["invalid_gaussians"] == 2
    assert doc["parameters"]["rot_0"]["nan"] == 1
    assert doc["parameters"]["scale_1"]["inf"] == 1
    assert doc["parameters"]["scale_1"]["max"] == pytest.approx(
        np.exp(np.delete(gs.log_scales[:, 1], 7)).max(), rel=1e-6
    )
