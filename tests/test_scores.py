"""Importance scores, source pixels and layers."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_gaussians

from phgs_cli.io.camera import Camera
from phgs_cli.reduce.pixels import grid_layers, pixel_values, source_pixels
from phgs_cli.reduce.scores import (
    ScoreContext,
    edge_score,
    im_score,
    laplacian_edges,
    local_entropy,
    select,
)


def test_laplacian_of_a_single_bright_pixel():
    img = np.zeros((5, 5, 3))
    img[2, 2] = 1.0
    e = laplacian_edges(img)
    # |4-neighbour Laplacian|: centre 4, its 4 neighbours 1, normalised by the max (4).
    expected = np.zeros((5, 5))
    expected[2, 2] = 1.0
    expected[1, 2] = expected[3, 2] = expected[2, 1] = expected[2, 3] = 0.25
    np.testing.assert_allclose(e, expected, atol=1e-12)
    assert laplacian_edges(np.full((4, 4, 3), 0.3)).max() == 0.0


def test_local_entropy_hand_cases():
    flat = np.full((6, 6, 3), 0.5)
    assert local_entropy(flat, radius=1).max() == 0.0
    half = np.zeros((4, 4, 3))
    half[:, 2:] = 0.99
    ent = local_entropy(half, radius=1, bins=4)
    # Window at (1, 1) covers columns 0..2: 6 dark, 3 bright -> H = h(1/3) bits, / log2(4).
    h = -(1 / 3) * np.log2(1 / 3) - (2 / 3) * np.log2(2 / 3)
    assert ent[1, 1] == pytest.approx(h / 2)


def _grid_scene(h=6, w=8, k=2, pad=0):
    """Gaussians on the rays through pixel centres, layer-major, deeper per layer."""
    cam = Camera(w, h, 10.0, 10.0, w / 2, h / 2)
    gh, gw = h + 2 * pad, w + 2 * pad
    j, i = np.meshgrid(np.arange(gw) - pad + 0.5, np.arange(gh) - pad + 0.5)
    rays = np.stack([(j - cam.cx) / cam.fx, (i - cam.cy) / cam.fy, np.ones_like(j)], -1).reshape(
        -1, 3
    )
    depth = np.concatenate([np.full(gh * gw, 2.0 + layer) for layer in range(k)])
    means = np.tile(rays, (k, 1)) * depth[:, None]
    gs = random_gaussians(len(means), k=0)
    gs.means[:] = means.astype(np.float32)
    return gs, cam


@pytest.mark.parametrize("pad", [0, 32])
def test_projected_layers_match_grid_order(pad):
    gs, cam = _grid_scene(pad=pad)
    px = source_pixels(gs.means, cam)
    np.testing.assert_array_equal(px.layer, grid_layers(len(gs), cam))
    assert px.inside.sum() == 2 * 6 * 8
    # Shuffling the file's order must not change any Gaussian's layer.
    perm = np.random.default_rng(0).permutation(len(gs))
    np.testing.assert_array_equal(source_pixels(gs.means[perm], cam).layer, px.layer[perm])


def _lexsort_ranks(col, row, z, front):
    """The slow reference: rank by depth in each (in front, row, column) group, ties by index."""
    order = np.lexsort((z, col, row, ~front))
    layer = np.zeros(len(col), dtype=np.int32)
    rank, prev = 0, None
    for i in order:
        key = (front[i], row[i], col[i])
        rank = rank + 1 if key == prev else 0
        prev = key
        layer[i] = rank if front[i] else 0
    return layer


@pytest.mark.parametrize("seed", range(4))
def test_depth_ranks_match_a_lexsort_of_pixel_and_depth(seed):
    # Few pixels, so groups hold several Gaussians; tied depths, Gaussians behind the camera
    # (whose coordinates are 0, as pixel (0, 0)'s), far-off pixels at the coordinate limit,
    # and one crowd larger than the insertion-sorted runs.
    from phgs_cli.reduce.pixels import _LIMIT, _depth_ranks

    rng = np.random.default_rng(seed)
    n = 3000
    col = rng.integers(-2, 4, n).astype(np.int32)
    row = rng.integers(-1, 3, n).astype(np.int32)
    col[:20], row[:20] = _LIMIT, -_LIMIT
    col[20:120], row[20:120] = 1, 1  # the crowd
    z = rng.choice([0.5, 1.0, 1.5, 2.0], n) + rng.choice([0.0, 1e-9], n)
    front = rng.uniform(size=n) > 0.2
    col[~front], row[~front], z[~front] = 0, 0, 0.0
    got = _depth_ranks(col, row, z, front)
    np.testing.assert_array_equal(got, _lexsort_ranks(col, row, z, front))
    crowd = front & (col == 1) & (row == 1)
    assert crowd.sum() > 32 and got[crowd].max() == crowd.sum() - 1
    # Depths that grow with the index put every run in depth order (a layer-major file's
    # front layer first): the ranks come from the runs' order alone, the same as well.
    z = np.where(front, np.sort(z), 0.0)
    np.testing.assert_array_equal(_depth_ranks(col, row, z, front),
                                  _lexsort_ranks(col, row, z, front))  # fmt: skip


def test_example_layers_agree_with_grid(example_dir):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.ply import read_gaussians

    gs = read_gaussians(example_dir / "dense.ply")
    cam = load_camera(example_dir / "camera.json")
    np.testing.assert_array_equal(source_pixels(gs.means, cam).layer, grid_layers(len(gs), cam))


def test_edge_score_is_zero_outside_and_behind():
    gs, cam = _grid_scene(pad=2)
    gs.means[0] = [0, 0, -1.0]  # behind the camera
    img = np.random.default_rng(0).random((6, 8, 3))
    ctx = ScoreContext(gs, cam, img)
    e = edge_score(ctx)
    assert e[~ctx.pixels.inside].max() == 0.0
    assert not ctx.pixels.inside[0]
    edges = laplacian_edges(img)
    inside = np.flatnonzero(ctx.pixels.inside)
    px = ctx.pixels
    np.testing.assert_array_equal(e[inside], edges[px.row[inside], px.col[inside]])


def test_im_score_formula_and_random_matches_per_layer_counts():
    gs, cam = _grid_scene(h=12, w=16, pad=0)
    img = np.random.default_rng(1).random((12, 16, 3))
    ctx = ScoreContext(gs, cam, img)
    im = im_score(ctx)
    edges = laplacian_edges(img).reshape(-1)
    expected = 2.0 * np.tile(edges, 2) + 1.0 / (1.0 + np.exp(-gs.opacity_logits.astype(np.float64)))
    np.testing.assert_allclose(im, expected, rtol=1e-12)
    m = 100
    kept_im = select("im", ctx, m, seed=4)
    kept_rm = select("random", ctx, m, seed=4)
    layers = ctx.pixels.layer
    assert len(kept_rm) == m
    np.testing.assert_array_equal(
        np.bincount(layers[kept_im], minlength=2), np.bincount(layers[kept_rm], minlength=2)
    )


@pytest.mark.parametrize(
    "name", ["im", "opacity", "edge", "entropy", "random", "contribution", "lightgaussian", "pup"]
)
def test_every_criterion_keeps_exactly_m_distinct_gaussians(example_dir, name):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.reduce.scores import score_names

    assert name in score_names()
    gs = read_gaussians(example_dir / "dense.ply")
    cam = load_camera(example_dir / "camera.json")
    ctx = ScoreContext(gs, cam, load_image(example_dir / "source.png"))
    kept = select(name, ctx, 1000, seed=0)
    assert len(kept) == 1000 and len(np.unique(kept)) == 1000
    np.testing.assert_array_equal(kept, select(name, ctx, 1000, seed=0))


def test_rank_weights_keep_order_and_zero_the_floor():
    from phgs_cli.reduce.scores import rank_weights

    s = np.array([-345.0, -20.0, -345.0, -5.0, -19.0])
    w = rank_weights(s)
    assert w[0] == w[2] == 0.0
    # Order among the rest follows the score: -20 < -19 < -5.
    assert w[1] < w[4] < w[3] and w[3] == 1.0


def test_pixel_values_equal_the_context_gather_by_hand():
    gs, cam = _grid_scene(pad=0)
    gs.means[0] = [0, 0, -1.0]  # behind the camera
    gs.means[1] = [1e9, 0.0, 1.0]  # far outside the image
    gs.means[2] = [0.0, -1e9, 1.0]
    pixel_map = np.random.default_rng(1).random((cam.height, cam.width))
    got = pixel_values(gs.means, cam, pixel_map)
    u, v, z = cam.project(gs.means)
    want = np.zeros(len(gs))
    for i in range(len(gs)):
        if z[i] > 0 and 0 <= u[i] < cam.width and 0 <= v[i] < cam.height:
            want[i] = pixel_map[int(np.floor(v[i])), int(np.floor(u[i]))]
    np.testing.assert_array_equal(got, want)
    assert got[:3].tolist() == [0.0, 0.0, 0.0] and (got > 0).sum() == 6 * 8 * 2 - 3
    np.testing.assert_array_equal(got, ScoreContext(gs, cam, np.zeros((cam.height, cam.width, 3)))
                                  .gather(pixel_map))  # fmt: skip
