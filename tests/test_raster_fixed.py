"""The fit's fixed-geometry projection (phgs_cli.raster.fixed) against the general kernels:
packed rows, radii, tile lists, renders and gradients."""

from __future__ import annotations

import numpy as np
import pytest

from phgs_cli.io.camera import Camera
from phgs_cli.raster.numpy_api import (
    Settings,
    backward_fixed,
    backward_numpy,
    fixed_view,
    forward_binned,
    forward_fixed,
    forward_numpy,
)
from phgs_cli.raster.project import CBL, CR, EY, PROJ_COLS, project_forward
from phgs_cli.raster.tiles import bin_gaussians


def _scene(n, degree, seed, behind=True):
    """Float32 parameters in front of (and, with ``behind``, some behind) a rotated camera."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    w2c = np.eye(4)
    w2c[:3, :3] = q if np.linalg.det(q) > 0 else -q
    w2c[:3, 3] = [0.1, -0.2, 0.3]
    cam = Camera(72, 50, 60.0, 62.0, 36.3, 24.7, w2c)
    z = rng.uniform(0.8, 4.0, n)
    if behind:
        z[: n // 20] *= -1.0
    pc = np.stack([rng.normal(0, 0.5, n) * z, rng.normal(0, 0.4, n) * z, z], 1)
    means = (pc - w2c[:3, 3]) @ w2c[:3, :3]
    arrays = [
        means,
        rng.normal(size=(n, 4)),
        np.log(rng.uniform(0.005, 0.12, (n, 3))),
        rng.normal(0.5, 1.8, n),  # some below the alpha threshold
        rng.normal(0, 0.4, (n, (degree + 1) ** 2, 3)),
    ]
    return [np.ascontiguousarray(a, np.float32) for a in arrays], cam


CASES = [(0, 0.0), (1, 0.3), (3, 0.3), (2, 0.0)]


@pytest.mark.parametrize(("degree", "eps2d"), CASES)
def test_the_fixed_projection_packs_the_rows_the_general_one_does(degree, eps2d):
    (means, quats, log_scales, logits, sh), cam = _scene(3000, degree, seed=degree)
    s = Settings.make(cam, degree, eps2d, 0.01, 1e10)
    n = len(means)
    ref = np.zeros((n, PROJ_COLS), np.float32)
    ref_r = np.empty((n, 2), np.int32)
    project_forward(means, quats, log_scales, logits, sh, degree, s.view, s.campos, s.intr,
                    eps2d, s.near, s.far, ref, ref_r)  # fmt: skip
    fv = fixed_view(means, quats, sh, s)
    got = np.zeros((n, PROJ_COLS), np.float32)
    got_r = np.empty((n, 2), np.int32)
    from phgs_cli.raster import fixed

    fixed.project(fv, log_scales, logits, sh[:, 0, :], got, got_r)
    vis = ref_r[:, 0] > 0
    assert 0.5 * n < vis.sum() < n  # culled ones present: behind, faint, off screen
    np.testing.assert_array_equal(got_r, ref_r)
    np.testing.assert_allclose(got[vis, : EY + 1], ref[vis, : EY + 1], rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(got[vis, CR : CBL + 1], ref[vis, CR : CBL + 1], atol=1e-6)
    # The binning in the view's order lists the same tiles, front to back, as sorting anew.
    a = bin_gaussians(ref, ref_r, cam.width, cam.height)
    b = bin_gaussians(got, got_r, cam.width, cam.height, fv.order)
    for x, y in zip((a[0], a[2], a[3]), (b[0], b[2], b[3]), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(("degree", "eps2d"), CASES)
def test_the_fixed_render_and_gradients_match_the_general_kernels(degree, eps2d):
    params, cam = _scene(2000, degree, seed=10 + degree)
    means, quats, log_scales, logits, sh = params
    s = Settings.make(cam, degree, eps2d, 0.01, 1e10)
    ref = forward_numpy(*params, s)
    fv = fixed_view(means, quats, sh, s)
    dc = np.ascontiguousarray(sh[:, 0, :])
    got = forward_fixed(fv, log_scales, logits, dc, cam.width, cam.height)
    np.testing.assert_allclose(got["color"], ref["color"], atol=2e-5)
    np.testing.assert_allclose(got["trans"], ref["trans"], atol=2e-5)
    target = np.random.default_rng(degree).uniform(0, 1, ref["color"].shape).astype(np.float32)
    v_color = ((2.0 / target.size) * (ref["color"] - target)).astype(np.float32)
    zeros = np.zeros(target.shape[:2], np.float32)
    g_ref = backward_numpy(params, ref, v_color, zeros, zeros, s)
    g_scales, g_logits, g_dc = backward_fixed(fv, log_scales, logits, dc, ref, v_color,
                                              cam.width, cam.height)  # fmt: skip
    for got_g, want in ((g_scales, g_ref[2]), (g_logits, g_ref[3]), (g_dc, g_ref[4][:, 0])):
        scale = np.abs(want).max()
        assert scale > 0
        np.testing.assert_allclose(got_g, want, atol=1e-4 * scale, rtol=1e-3)


def test_a_strided_colour_view_reads_the_same_as_a_copy():
    (means, quats, log_scales, logits, sh), cam = _scene(500, 1, seed=3, behind=False)
    s = Settings.make(cam, 1, 0.3, 0.01, 1e10)
    fv = fixed_view(means, quats, sh, s)
    a = forward_fixed(fv, log_scales, logits, sh[:, 0, :], cam.width, cam.height)
    b = forward_fixed(fv, log_scales, logits, sh[:, 0, :].copy(), cam.width, cam.height)
    np.testing.assert_array_equal(a["color"], b["color"])


def _grown(log_scales, logits, rng, scale_step, logit_step):
    """Parameters moved as Adam moves them: every element by at most the given step."""
    return (
        (log_scales + rng.uniform(-scale_step, scale_step, log_scales.shape)).astype(np.float32),
        (logits + rng.uniform(-logit_step, logit_step, logits.shape)).astype(np.float32),
    )


@pytest.mark.parametrize(("degree", "eps2d"), CASES)
def test_kept_tile_lists_render_and_differentiate_as_fresh_ones(degree, eps2d):
    # Lists made once, then the scales and opacities grow up to the room the lists were
    # made with: the render through them equals the one through lists made afresh at every
    # step bit for bit, and its gradients to float32 rounding. The backward walks a tile's
    # list in batches back from its last contributor; a kept list's other entries move the
    # batches' edges, so a Gaussian's span of rows (and the lanes its pixels are summed in)
    # can differ where the extra rows add nothing.
    from phgs_cli.raster.fixed import bin_view

    (means, quats, log_scales, logits, sh), cam = _scene(3000, degree, seed=10 + degree)
    s = Settings.make(cam, degree, eps2d, 0.01, 1e10)
    fv = fixed_view(means, quats, sh, s)
    dc = np.ascontiguousarray(sh[:, 0, :])
    bins = bin_view(fv, log_scales, logits, dc, s.width, s.height)
    rng = np.random.default_rng(degree)
    v_color = rng.normal(size=(s.height, s.width, 3)).astype(np.float32)
    for share in (0.0, 0.5, 1.0):
        ls, lg = _grown(log_scales, logits, rng, share * bins.scale_room,
                        share * bins.logit_room)  # fmt: skip
        fresh = forward_fixed(fv, ls, lg, dc, s.width, s.height)
        kept = forward_binned(fv, bins, ls, lg, dc, s.width, s.height)
        assert kept is not None
        assert len(kept["ids"]) >= len(fresh["ids"])
        for key in ("color", "trans", "depth"):
            np.testing.assert_array_equal(kept[key], fresh[key])
        np.testing.assert_array_equal(kept["radii"], fresh["radii"])
        for a, b in zip(backward_fixed(fv, ls, lg, dc, fresh, v_color, s.width, s.height),
                        backward_fixed(fv, ls, lg, dc, kept, v_color, s.width, s.height),
                        strict=True):  # fmt: skip
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * np.abs(b).max())
    # Gaussians below the alpha threshold even at the grown opacity are not listed; raised
    # far past the room, they are drawn, and the lists say they must be made again.
    faint = logits.copy()
    faint[:300] = -20.0
    bins = bin_view(fv, log_scales, faint, dc, s.width, s.height)
    assert not bins.listed[:300].any()
    assert forward_binned(fv, bins, log_scales, faint, dc, s.width, s.height) is not None
    assert forward_binned(fv, bins, log_scales, logits, dc, s.width, s.height) is None


def test_kept_tile_lists_run_out_of_room_as_their_steps_add_up():
    from phgs_cli.raster.fixed import BIN_COV_GROWTH, BIN_LOGIT_GROWTH, bin_view

    (means, quats, log_scales, logits, sh), cam = _scene(200, 0, seed=3)
    s = Settings.make(cam, 0, 0.3, 0.01, 1e10)
    fv = fixed_view(means, quats, sh, s)
    bins = bin_view(fv, log_scales, logits, np.ascontiguousarray(sh[:, 0, :]), s.width, s.height)
    # The room: half the log of the covariance growth (log-scales), the logit growth, each
    # less a thousandth for rounding.
    assert bins.scale_room == pytest.approx(0.5 * np.log(BIN_COV_GROWTH), rel=1e-2)
    assert bins.scale_room < 0.5 * np.log(BIN_COV_GROWTH)
    assert bins.logit_room == pytest.approx(BIN_LOGIT_GROWTH, rel=1e-2)
    steps = [bins.grew(0.02, 0.1) for _ in range(5)]  # 0.10 and 0.5 spent: room left
    assert steps == [True] * 5
    assert bins.grew(0.02, 0.0) is False  # 0.12 log-scale > 0.5 log 1.25
    other = bin_view(fv, log_scales, logits, np.ascontiguousarray(sh[:, 0, :]), s.width, s.height)
    assert other.grew(0.0, 0.6) is True and other.grew(0.0, 0.6) is False


def test_one_depth_sort_serves_every_pose_that_shares_the_depth_row():
    # Cameras moved sideways and resized keep the source's depth of every mean: the order
    # sorted once at the source binds each of their renders into the tile lists a fresh sort
    # gives, and is the order the fixed projection sorts at each of them.
    from phgs_cli.raster.numpy_api import shared_depth_order
    from phgs_cli.raster.tiles import depth_candidates, depth_key

    params, cam = _scene(4000, 1, seed=21)
    means = params[0]
    moved = []
    for dx, dy, size in ((0.0, 0.0, 1), (0.3, 0.0, 1), (0.0, -0.2, 2), (-0.25, 0.1, 1)):
        w2c = np.array(cam.world_to_camera, dtype=np.float64)
        w2c[:3, 3] -= (dx, dy, 0.0)
        c = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, w2c)
        moved.append(c.scaled_to(cam.width * size, cam.height * size))
    keys = {depth_key(Settings.make(c, 1, 0.3, 0.01, 1e10).view) for c in moved}
    assert len(keys) == 1
    order = shared_depth_order(means)
    for c in moved:
        s = Settings.make(c, 1, 0.3, 0.01, 1e10)
        fresh = forward_numpy(*params, s)
        shared = forward_numpy(*params, s, candidates=order(s))
        assert 0 < len(fresh["order"]) < len(means)  # some culled: behind, off screen
        for key in ("order", "offsets", "ids", "color", "trans", "last", "weight_sum"):
            np.testing.assert_array_equal(shared[key], fresh[key])
        sorted_here = fixed_view(*params[:2], params[4], s)
        np.testing.assert_array_equal(fixed_view(*params[:2], params[4], s, order(s)).order,
                                      sorted_here.order)  # fmt: skip
    # A turned camera has other depths: its own order.
    w2c = np.array(cam.world_to_camera, dtype=np.float64)
    turn = np.array([[np.cos(0.3), 0.0, np.sin(0.3)], [0.0, 1.0, 0.0],
                     [-np.sin(0.3), 0.0, np.cos(0.3)]])  # fmt: skip
    w2c[:3] = turn @ w2c[:3]
    back = Settings.make(Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, w2c),
                         1, 0.3, 0.01, 1e10)  # fmt: skip
    assert depth_key(back.view) not in keys
    np.testing.assert_array_equal(order(back), depth_candidates(means, back.view, 0.01, 1e10))
    assert not np.array_equal(order(back), order(Settings.make(moved[0], 1, 0.3, 0.01, 1e10)))


@pytest.mark.parametrize(("degree", "eps2d"), CASES)
def test_the_colour_backward_gives_the_full_backwards_colour_columns(degree, eps2d):
    # The fit's backward drops the mean, depth and alpha terms; what it keeps must be the
    # general backward's conic, opacity and colour gradients.
    from phgs_cli.raster.numpy_api import colour_gradients, pixel_gradients

    params, cam = _scene(2000, degree, seed=20 + degree)
    fwd = forward_numpy(*params, Settings.make(cam, degree, eps2d, 0.01, 1e10))
    rng = np.random.default_rng(degree)
    v_color = rng.normal(0, 1e-4, fwd["color"].shape).astype(np.float32)
    full = pixel_gradients(fwd, v_color, None, None, cam.width, cam.height)[:, 2:9]
    got = colour_gradients(fwd, v_color, cam.width, cam.height)
    scale = np.abs(full).max(axis=0)
    assert (scale > 0).all()
    np.testing.assert_allclose(got, full, rtol=1e-4, atol=1e-5 * scale.max())


def test_buffers_reused_across_views_and_steps_give_what_fresh_arrays_give():
    # One Scratch serves two views whose tile lists differ in length, visited in turn, as
    # the fit's steps visit them: every render and gradient equals the one made with new
    # arrays, bit for bit, although each buffer still holds the previous visit's values.
    from phgs_cli.raster.fixed import bin_view
    from phgs_cli.raster.scratch import Scratch

    (means, quats, log_scales, logits, sh), cam = _scene(3000, 1, seed=21)
    wide = Camera(cam.width * 2, cam.height, cam.fx, cam.fy, cam.cx * 2, cam.cy,
                  cam.world_to_camera)  # fmt: skip
    dc = np.ascontiguousarray(sh[:, 0, :])
    views = []
    for c in (cam, wide, cam):
        s = Settings.make(c, 1, 0.3, 0.01, 1e10)
        fv = fixed_view(means, quats, sh, s)
        views.append((s, fv, bin_view(fv, log_scales, logits, dc, s.width, s.height)))
    assert len(views[0][2].order) != len(views[1][2].order)
    scratch = Scratch()
    rng = np.random.default_rng(4)
    for step, (s, fv, bins) in enumerate(views * 2):
        lg = logits + np.float32(0.01 * step)
        v_color = rng.normal(size=(s.height, s.width, 3)).astype(np.float32)
        fresh = forward_binned(fv, bins, log_scales, lg, dc, s.width, s.height)
        reused = forward_binned(fv, bins, log_scales, lg, dc, s.width, s.height, scratch)
        for key in ("color", "trans", "depth", "last", "radii"):
            np.testing.assert_array_equal(reused[key], fresh[key])
        # The rows' columns past EY pad them to 16 and are never written.
        np.testing.assert_array_equal(reused["proj"][:, : EY + 1], fresh["proj"][:, : EY + 1])
        want = backward_fixed(fv, log_scales, lg, dc, fresh, v_color, s.width, s.height)
        got = backward_fixed(fv, log_scales, lg, dc, reused, v_color, s.width, s.height,
                             scratch)  # fmt: skip
        for a, b in zip(want, got, strict=True):
            np.testing.assert_array_equal(a, b)
        assert np.any(want[1] != 0)


def test_a_scratch_buffer_grows_and_hands_out_prefixes():
    from phgs_cli.raster.scratch import Scratch

    scratch = Scratch()
    a = scratch.empty("x", (10, 4), np.float32)
    a[:] = 7.0
    b = scratch.zeros("x", (6, 4), np.float32)
    assert b.shape == (6, 4) and b.flags.c_contiguous and np.shares_memory(a, b)
    assert not b.any() and (a[6:] == 7.0).all()
    # Another shape and dtype that fits in the bytes: the same memory, aligned for it.
    c = scratch.empty("x", (5, 2), np.float64)
    assert c.shape == (5, 2) and c.dtype == np.float64 and np.shares_memory(a, c)
    assert c.flags.aligned and c.flags.c_contiguous
    d = scratch.empty("x", (12, 4), np.float32)  # more bytes: a new buffer
    assert d.shape == (12, 4) and not np.shares_memory(a, d)
    assert not np.shares_memory(d, scratch.empty("y", (12, 4), np.float32))
