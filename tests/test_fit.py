"""The test-time fit: source view and nearby views, the numpy loop against its autograd twin."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phgs_cli.errors import UsageError
from phgs_cli.fit import (
    FitOptions,
    FitView,
    default_iterations,
    default_steps,
    dense_target,
    dense_targets,
    fit_iterations,
    fit_source_view,
    fit_source_views,
    fit_views,
    footprint_rates,
    median_depth,
    nearby_cameras,
    nearby_scale_for,
    nearby_views_for,
    view_schedule,
)
from phgs_cli.fit.antialias import widen_footprints
from phgs_cli.fit.options import with_iterations
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera, load_camera
from phgs_cli.io.image import load_image
from phgs_cli.io.ply import read_gaussians
from phgs_cli.raster import render_image as render


def _scene(example_dir, n=4000):
    gs = read_gaussians(example_dir / "dense.ply")
    gs = gs.subset(np.arange(0, len(gs), len(gs) // n)[:n])  # spread over the whole image
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    return gs, img, cam


def _shifted(gs, dc=0.3, logit=-1.0):
    return replace(gs, sh_dc=gs.sh_dc + dc, opacity_logits=gs.opacity_logits + logit)


def test_nearby_cameras_move_by_the_baseline_and_keep_the_orientation():
    cam = Camera(64, 48, 50.0, 50.0, 32.0, 24.0)  # at the origin, looking down +z
    right, left, down, up, back = nearby_cameras(cam, depth=2.0, n=5, baseline=0.1)
    for c, centre in [
        (right, (0.2, 0, 0)), (left, (-0.2, 0, 0)), (down, (0, 0.2, 0)), (up, (0, -0.2, 0)),
        (back, (0, 0, 0.2)),
    ]:  # fmt: skip
        w2c = np.asarray(c.world_to_camera)
        np.testing.assert_allclose(w2c[:3, :3], np.eye(3))
        np.testing.assert_allclose(-w2c[:3, :3].T @ w2c[:3, 3], centre, atol=1e-12)
    # A point 2 in front of the source: 0.2 to the camera's right it sits 5 pixels left.
    u, _, _ = right.project(np.array([[0.0, 0.0, 2.0]]))
    assert u[0] == pytest.approx(32.0 - 50.0 * 0.2 / 2.0)
    assert nearby_cameras(cam, 2.0, 0, 0.1) == []


def test_median_depth_counts_only_what_is_in_front(example_dir):
    gs, _, cam = _scene(example_dir, n=5)
    w2c = np.asarray(cam.world_to_camera)
    # Centres at depths 1, 2, 3, 7 and one behind the camera, built in camera space.
    cam_pts = np.array([[0, 0, 1], [0.1, 0, 2], [0, 0.1, 3], [0, 0, 7], [0, 0, -5]], float)
    world = (cam_pts - w2c[:3, 3]) @ w2c[:3, :3]  # inverse of R x + t, R orthonormal
    assert median_depth(replace(gs, means=world), cam) == pytest.approx(2.5)


def test_the_schedule_visits_the_views_in_turn_and_ends_at_the_source():
    assert view_schedule(7, 3) == [0, 1, 2, 0, 1, 2, 0, 0]
    assert view_schedule(3, 1) == [0, 0, 0, 0]
    assert view_schedule(0, 5) == [0]


def test_the_fit_pulls_a_shifted_set_back_and_never_ends_worse(example_dir):
    from phgs_cli.errors import UsageError

    gs, img, cam = _scene(example_dir)
    truth = render(gs, cam, 0.3)
    shifted = replace(gs, sh_dc=gs.sh_dc + 0.3, opacity_logits=gs.opacity_logits - 1.0)
    res = fit_source_view(shifted, truth, cam, FitOptions(iterations=15))
    assert len(res.psnr_by_iteration) == 16
    assert res.psnr_by_iteration[res.iteration_kept] == max(res.psnr_by_iteration)
    assert res.psnr_by_iteration[res.iteration_kept] > res.psnr_by_iteration[0] + 3.0
    # Means and rotations are never fitted.
    np.testing.assert_array_equal(res.gaussians.means, gs.means)
    np.testing.assert_array_equal(res.gaussians.quats, gs.quats)
    # Zero iterations hand the set back as given, or as widened (the default) where the
    # widened set is no worse at the source view; against the set's own render it is.
    assert fit_source_view(gs, truth, cam, FitOptions(iterations=0, antialias=0.0)).gaussians is gs
    widened = widen_footprints(gs, cam, 0.5)
    wide = fit_source_view(gs, render(widened, cam, 0.3), cam, FitOptions(iterations=0))
    np.testing.assert_array_equal(wide.gaussians.log_scales, widened.log_scales)
    assert (wide.antialias_px, wide.antialias_dropped) == (0.5, False)
    plain = fit_source_view(gs, truth, cam, FitOptions(iterations=0))
    assert plain.gaussians is gs and (plain.antialias_px, plain.antialias_dropped) == (0.0, True)
    with pytest.raises(UsageError, match="cannot fit 'means'"):
        FitOptions(rates=(("means", 0.1),))


def test_the_numpy_fit_matches_the_autograd_fit_and_leaves_its_input_alone(example_dir):

    gs, img, cam = _scene(example_dir)
    shifted = replace(gs, sh_dc=gs.sh_dc + 0.2, opacity_logits=gs.opacity_logits - 0.5)
    before = {k: getattr(shifted, k).copy() for k in ("sh_dc", "opacity_logits", "log_scales")}
    fast = fit_source_view(shifted, img, cam, FitOptions(iterations=6))
    slow = fit_source_view(shifted, img, cam, FitOptions(iterations=6), backend="torch")
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(shifted, k), v)
    np.testing.assert_allclose(fast.psnr_by_iteration, slow.psnr_by_iteration, atol=1e-3)
    assert fast.iteration_kept == slow.iteration_kept
    for k in before:
        np.testing.assert_allclose(
            getattr(fast.gaussians, k), getattr(slow.gaussians, k), atol=1e-4
        )
    np.testing.assert_allclose(fast.render, slow.render, atol=1e-4)


def test_default_steps_follow_the_keep_ratio_and_the_dilation():
    # (steps, rate factor): a dilated file (or dilation not known, the rasterizer's default)
    for eps2d in (0.3, None):
        assert default_steps(0.1, eps2d) == default_steps(0.25, eps2d) == (15, 1.5)
        assert default_steps(0.2501, eps2d) == default_steps(0.5, eps2d) == (10, 1.5)
        assert default_steps(0.5001, eps2d) == default_steps(1.0, eps2d) == (7, 1.5)
    # without dilation
    assert default_steps(0.1, 0.0) == default_steps(0.25, 0.0) == (20, 1.0)
    assert default_steps(0.2501, 0.0) == default_steps(0.5, 0.0) == (10, 1.5)
    assert default_steps(0.5001, 0.0) == default_steps(0.75, 0.0) == (5, 1.0)
    # several source views, whatever the ratio; a lone view without its dense set
    assert default_steps(0.1, 0.3, several=True) == default_steps(0.9, None, True) == (15, 1.5)
    assert default_steps(0.1, 0.0, several=True) == default_steps(None, 0.0, True) == (20, 1.0)
    assert default_steps(None, 0.3) == default_steps(None, 0.0) == (20, 1.0)
    assert default_iterations(0.25, 0.0) == 20 and default_iterations(0.75, 0.0) == 5
    assert fit_iterations(FitOptions(), 25, 100, 0.3) == 15
    assert fit_iterations(FitOptions(), 50, 100, 0.0) == 10
    assert fit_iterations(FitOptions(), 50, None, 0.3) == 20
    assert fit_iterations(FitOptions(iterations=7), 50, 100) == 7
    assert fit_iterations(FitOptions(iterations=0), 50, 100) == 0
    assert FitOptions().fits and not FitOptions(iterations=0).fits


def test_the_default_rates_scale_with_the_default_steps():
    base = (("sh_dc", 0.01), ("opacity_logits", 0.05), ("log_scales", 0.005))
    scaled = {"sh_dc": 0.015, "opacity_logits": 0.075, "log_scales": 0.0075}
    assert FitOptions().rates == base

    def fitted(options, n, eps2d, several=False):
        out = with_iterations(options, n, 100, eps2d, several)
        return out.iterations, dict(out.rates)

    assert fitted(FitOptions(), 25, 0.3) == (15, pytest.approx(scaled, rel=1e-12))
    assert fitted(FitOptions(), 50, 0.0) == (10, pytest.approx(scaled, rel=1e-12))
    assert fitted(FitOptions(), 25, 0.0) == (20, dict(base))
    assert fitted(FitOptions(), 75, 0.3) == (7, pytest.approx(scaled, rel=1e-12))
    assert fitted(FitOptions(), 75, 0.3, several=True) == (15, pytest.approx(scaled, rel=1e-12))
    assert fitted(FitOptions(iterations=15), 25, 0.3) == (15, dict(base))  # steps given
    own = (("sh_dc", 0.02),)
    assert fitted(FitOptions(rates=own), 25, 0.3) == (15, dict(own))  # rates given


def test_the_default_fit_is_the_fit_asked_for_with_its_steps_and_rates(example_dir):
    gs, _, cam = _scene(example_dir)
    truth = render(gs, cam, 0.3)
    opts = FitOptions(nearby_views=2, antialias=0.0)
    fast = tuple((k, 1.5 * r) for k, r in opts.rates)

    def same(a, b):
        return all(np.array_equal(getattr(a.gaussians, k), getattr(b.gaussians, k))
                   for k in ("log_scales", "opacity_logits", "sh_dc"))  # fmt: skip

    # Half of a dilated file: 10 steps at 1.5x the rates, the very fit asked for so, and not
    # the fit of 10 steps at the rates.
    half = _shifted(gs).subset(np.arange(len(gs) // 2))
    got = fit_source_view(half, truth, cam, opts, dense=gs)
    assert (got.steps, got.iterations_evaluated, got.rates) == (10, [0, 3, 6, 9, 10], fast)
    asked = fit_source_view(half, truth, cam, replace(opts, iterations=10, rates=fast), dense=gs)
    plain = fit_source_view(half, truth, cam, replace(opts, iterations=10), dense=gs)
    assert same(got, asked) and not same(got, plain)
    # A quarter of it: 15 steps at 1.5x.
    quarter = half.subset(np.arange(len(gs) // 4))
    coarse = fit_source_view(quarter, truth, cam, opts, dense=gs)
    assert (coarse.steps, coarse.iterations_evaluated[-1], coarse.rates) == (15, 15, fast)
    asked = fit_source_view(quarter, truth, cam, replace(opts, iterations=15, rates=fast),
                            dense=gs)  # fmt: skip
    assert same(coarse, asked)
    # Three quarters of a file without dilation: 5 steps at the rates.
    three = _shifted(gs).subset(np.arange(len(gs) * 3 // 4))
    undilated = fit_source_view(three, render(gs, cam, 0.0), cam, opts, 0.0, dense=gs)
    assert (undilated.steps, undilated.iterations_evaluated) == (5, [0, 3, 5])
    assert undilated.rates == opts.rates
    # Several source views of a dilated file: 15 steps at 1.5x whatever the ratio.
    views = [FitView(truth, cam), FitView(render(gs, cam, 0.3), cam)]
    several = fit_source_views(half, views, FitOptions(antialias=0.0), 0.3, dense=gs)
    assert (several.steps, several.iterations_evaluated[-1], several.rates) == (15, 15, fast)
    asked = fit_source_views(half, views, FitOptions(antialias=0.0, iterations=15, rates=fast),
                             0.3, dense=gs)  # fmt: skip
    assert same(several, asked)


def test_nearby_views_pull_the_set_towards_the_dense_renders_beside_the_source(example_dir):
    gs, _, cam = _scene(example_dir)
    truth = render(gs, cam, 0.3)
    start = _shifted(gs)
    opts = FitOptions(iterations=15, nearby_views=2, baseline=0.05)
    res = fit_source_view(start, truth, cam, opts, dense=gs)
    assert res.views == 3
    assert res.iterations_evaluated == [0, 3, 6, 9, 12, 15]
    assert res.psnr_by_iteration[-1] > res.psnr_by_iteration[0] + 3.0
    side = nearby_cameras(cam, median_depth(gs, cam), 2, 0.05)[1]

    def err(g):
        return float(np.mean((render(g, side, 0.3) - render(gs, side, 0.3)) ** 2))

    assert err(res.gaussians) < 0.25 * err(start)
    # Without the dense set there is nothing to render beside the source.
    assert fit_source_view(start, truth, cam, opts).views == 1


def test_the_numpy_fit_matches_the_autograd_fit_with_nearby_views(example_dir):
    gs, img, cam = _scene(example_dir)
    start = _shifted(gs, 0.2, -0.5)
    opts = FitOptions(iterations=7, nearby_views=3, baseline=0.08)
    fast = fit_source_view(start, img, cam, opts, dense=gs)
    slow = fit_source_view(start, img, cam, opts, dense=gs, backend="torch")
    assert fast.iterations_evaluated == slow.iterations_evaluated == [0, 4, 7]
    np.testing.assert_allclose(fast.psnr_by_iteration, slow.psnr_by_iteration, atol=1e-3)
    assert fast.iteration_kept == slow.iteration_kept
    for k in ("sh_dc", "opacity_logits", "log_scales"):
        np.testing.assert_allclose(
            getattr(fast.gaussians, k), getattr(slow.gaussians, k), atol=1e-4
        )


def test_the_views_beside_a_supersampled_source_are_smaller_by_default():
    # Hand-worked: 2 x 2 samples a pixel (eps2d 0) at 0.75 of the size is 1.5 samples a
    # source-view pixel each side; dilated files keep the source view's size.
    assert nearby_scale_for(FitOptions(), 0.0) == 0.75
    assert nearby_scale_for(FitOptions(), 0.3) == 1.0
    assert nearby_scale_for(FitOptions(supersample=1), 0.0) == 1.0
    assert nearby_scale_for(FitOptions(supersample=2), 0.3) == 0.75
    assert nearby_scale_for(FitOptions(nearby_scale=0.5), 0.0) == 0.5
    assert nearby_scale_for(FitOptions(nearby_scale=1.0), 0.0) == 1.0


def test_the_views_beside_the_source_number_two_or_four_for_a_file_without_dilation(example_dir):
    # docs/how-it-works.md: 2 beside a dilated file, 4 (also down and up) beside one without.
    assert nearby_views_for(FitOptions(), 0.3) == 2
    assert nearby_views_for(FitOptions(), 0.0) == 4
    assert nearby_views_for(FitOptions(nearby_views=0), 0.0) == 0
    assert nearby_views_for(FitOptions(nearby_views=6), 0.3) == 6
    gs, img, cam = _scene(example_dir)
    for eps2d, n in ((0.3, 2), (0.0, 4)):
        views = fit_views(gs, img, cam, FitOptions(iterations=2), eps2d)
        want = nearby_cameras(cam, median_depth(gs, cam), n, FitOptions().baseline)
        assert len(views) == 1 + n
        for v, c in zip(views[1:], want, strict=True):
            np.testing.assert_array_equal(v.camera.world_to_camera, c.world_to_camera)


def test_the_views_beside_the_source_take_the_asked_size(example_dir):
    gs, img, cam = _scene(example_dir)
    for eps2d, scale, size in [
        (0.0, None, (round(cam.width * 0.75), round(cam.height * 0.75))),
        (0.3, None, (cam.width, cam.height)),
        (0.3, 0.5, (round(cam.width * 0.5), round(cam.height * 0.5))),
    ]:
        opts = FitOptions(iterations=2, nearby_views=2, nearby_scale=scale)
        views = fit_views(gs, img, cam, opts, eps2d)
        assert (views[0].camera.width, views[0].camera.height) == (cam.width, cam.height)
        full = nearby_cameras(cam, median_depth(gs, cam), 2, opts.baseline)
        for v, c in zip(views[1:], full, strict=True):
            assert (v.camera.width, v.camera.height) == size
            assert v.image.shape == (size[1], size[0], 3)
            # The same camera at a smaller size: intrinsics scaled, pose kept.
            assert v.camera.fx == pytest.approx(c.fx * size[0] / cam.width)
            np.testing.assert_array_equal(v.camera.world_to_camera, c.world_to_camera)
        res = fit_source_view(gs, img, cam, opts, eps2d, dense=gs)
        assert res.nearby_size == size


def test_a_supersampled_target_keeps_the_light_of_a_sub_pixel_gaussian():
    # One Gaussian of 0.3 px standard deviation, opacity 0.5, white, centred on the corner
    # between four pixel centres, no dilation. A photograph would hold its whole light,
    # opacity * 2 pi sigma^2 = 0.283 px^2 per channel. One sample per pixel sees only the
    # four centres at 0.5 px along each axis: 4 * 0.5 * exp(-0.25 / 0.09) = 0.124.
    cam = Camera(16, 16, 100.0, 100.0, 8.0, 8.0)
    sigma_px, z = 0.3, 2.0
    one = GaussianSet(
        means=np.array([[0.0, 0.0, z]], np.float32),
        quats=np.array([[1.0, 0.0, 0.0, 0.0]], np.float32),
        log_scales=np.full((1, 3), np.log(sigma_px * z / 100.0), np.float32),
        opacity_logits=np.zeros(1, np.float32),
        sh_dc=np.full((1, 3), 0.5 / 0.28209479177387814, np.float32),
        sh_rest=np.zeros((1, 0, 3), np.float32),
    )
    light = 0.5 * 2 * np.pi * sigma_px**2
    plain = dense_target(one, cam, eps2d=0.0, supersample=1)[..., 0].sum()
    fine = dense_target(one, cam, eps2d=0.0, supersample=4)[..., 0].sum()
    assert plain == pytest.approx(4 * 0.5 * np.exp(-0.25 / sigma_px**2), rel=0.02)
    assert fine == pytest.approx(light, rel=0.03)
    np.testing.assert_array_equal(
        dense_target(one, cam, 0.0, 1), np.clip(render(one, cam, 0.0), 0, 1).astype(np.float32)
    )
    with pytest.raises(UsageError, match="supersample must be 1..4"):
        FitOptions(supersample=5)
    # By default only renders without dilation are supersampled (2 x 2 samples a pixel).
    photo = np.zeros((16, 16, 3), np.float32)
    for eps2d, s in ((0.0, 2), (0.3, 1)):
        beside = fit_views(one, photo, cam, FitOptions(nearby_views=1), eps2d)[1]
        np.testing.assert_array_equal(beside.image, dense_target(one, beside.camera, eps2d, s))


@pytest.mark.parametrize("eps2d", [0.0, 0.3])
def test_the_dense_render_at_the_source_comes_with_the_dense_targets(example_dir, eps2d):
    # The check's render of the dense set at the source view is made in the targets' pass:
    # the same values as rendering it on its own, the same targets as fit_views'.
    from phgs_cli.fit.views import fit_views_and_source

    gs, img, cam = _scene(example_dir)
    opts = FitOptions(iterations=2)
    views, source = fit_views_and_source(gs, img, cam, opts, eps2d)
    np.testing.assert_array_equal(source, render(gs, cam, eps2d))
    alone = fit_views(gs, img, cam, opts, eps2d)
    assert len(views) == len(alone) == 1 + nearby_views_for(opts, eps2d)
    for v, w in zip(views, alone, strict=True):
        np.testing.assert_array_equal(v.image, w.image)
    assert fit_source_view(gs, img, cam, opts, eps2d, dense=gs).dense_render is not None
    # A source target that is that render already is not rendered again.
    again, none = fit_views_and_source(gs, img, cam, opts, eps2d, source=False)
    assert none is None and len(again) == len(views)
    for v, w in zip(again, views, strict=True):
        np.testing.assert_array_equal(v.image, w.image)
    assert (
        fit_source_view(gs, img, cam, opts, eps2d, dense=gs, dense_source=True).dense_render is None
    )
    # No dense target, no render: the check makes its own.
    for none in (FitOptions(iterations=0), FitOptions(iterations=2, nearby_views=0)):
        assert fit_views_and_source(gs, img, cam, none, eps2d)[1] is None
    assert fit_source_view(gs, img, cam, opts, eps2d).dense_render is None


@pytest.mark.parametrize("samples", [1, 2])
def test_dense_targets_match_one_render_per_camera(example_dir, samples):
    # The reference: each camera rendered on its own, every sample clipped as metrics clip it,
    # the samples of a pixel averaged in float64.
    gs, _, cam = _scene(example_dir)
    cams = [c.scaled_to(cam.width // 2, cam.height // 2)
            for c in nearby_cameras(cam, median_depth(gs, cam), 3, 0.1)]  # fmt: skip
    got = dense_targets(gs, cams, 0.0, samples)
    assert len(got) == 3
    for c, img in zip(cams, got, strict=True):
        fine = render(gs, c.scaled_to(c.width * samples, c.height * samples), 0.0)
        want = fine.reshape(c.height, samples, c.width, samples, 3).mean(axis=(1, 3))
        assert img.dtype == np.float32 and img.shape == (c.height, c.width, 3)
        np.testing.assert_array_equal(img, np.clip(want, 0, 1).astype(np.float32))
    assert dense_targets(gs, [], 0.0, samples) == []


def test_footprint_rates_by_hand():
    # fx = 100: at depth 2 one unit of scale across the ray is 50 px; along the ray, 0.
    cam = Camera(width=64, height=64, fx=100.0, fy=100.0, cx=32.0, cy=32.0)
    means = np.array([[0.0, 0.0, 2.0], [2.0, 0.0, 2.0], [0.0, 0.0, -1.0]], np.float32)
    gs = GaussianSet(
        means=means,
        quats=np.tile(np.array([1.0, 0, 0, 0], np.float32), (3, 1)),
        log_scales=np.zeros((3, 3), np.float32),
        opacity_logits=np.zeros(3, np.float32),
        sh_dc=np.zeros((3, 3), np.float32),
        sh_rest=np.zeros((3, 0, 3), np.float32),
    )
    k = footprint_rates(gs, cam)
    np.testing.assert_allclose(k[0], [50.0, 50.0, 0.0], atol=1e-9)
    # On the 45 degree ray through (2, 0, 2), x and z axes are seen at sin 45.
    s45 = 50.0 * np.sqrt(0.5)
    np.testing.assert_allclose(k[1], [s45, 50.0, s45], atol=1e-9)
    np.testing.assert_array_equal(k[2], [0.0, 0.0, 0.0])  # behind the camera: culled


def test_footprint_rates_follow_each_gaussians_rotation():
    # A quarter turn about y (any quaternion norm) takes the x axis along the ray through
    # (0, 0, 2) and the z axis across it: 0, 50 and 50 px per unit of scale.
    cam = Camera(width=64, height=64, fx=100.0, fy=100.0, cx=32.0, cy=32.0)
    h = np.sqrt(0.5)
    gs = GaussianSet(
        means=np.array([[0.0, 0.0, 2.0]], np.float32),
        quats=np.array([[3 * h, 0.0, 3 * h, 0.0]], np.float32),
        log_scales=np.zeros((1, 3), np.float32),
        opacity_logits=np.zeros(1, np.float32),
        sh_dc=np.zeros((1, 3), np.float32),
        sh_rest=np.zeros((1, 0, 3), np.float32),
    )
    np.testing.assert_allclose(footprint_rates(gs, cam)[0], [0.0, 50.0, 50.0], atol=1e-4)


def test_rotation_matrices_match_the_torch_twin():
    import torch

    from phgs_cli.gaussians import quat_to_rotmat
    from phgs_cli.raster.torch_impl import quat_to_rotmat as torch_rotmat

    q = np.random.default_rng(3).normal(size=(257, 4)) * 3.0
    want = torch_rotmat(torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(quat_to_rotmat(q), want, atol=1e-12)
    assert quat_to_rotmat(q[:0]).shape == (0, 3, 3)


def _extent(gs, cam):
    return float(np.sum(footprint_rates(gs, cam) * np.exp(gs.log_scales.astype(np.float64))))


def test_the_footprint_term_shrinks_the_set_and_keeps_the_fit(example_dir):
    gs, img, cam = _scene(example_dir)
    start = _shifted(gs)
    free = fit_source_view(start, img, cam, FitOptions(iterations=10, footprint=0.0))
    pulled = fit_source_view(start, img, cam, FitOptions(iterations=10, footprint=0.05))
    assert _extent(pulled.gaussians, cam) < 0.97 * _extent(free.gaussians, cam)
    assert pulled.iteration_kept > 0
    assert max(pulled.psnr_by_iteration) > pulled.psnr_by_iteration[0] + 1.0
    assert max(pulled.psnr_by_iteration) > max(free.psnr_by_iteration) - 0.3
    # Off, the term changes nothing: the fit is the plain image fit.
    plain = fit_source_view(start, img, cam, FitOptions(iterations=10, footprint=0.0))
    np.testing.assert_array_equal(plain.gaussians.log_scales, free.gaussians.log_scales)


def test_a_gaussian_the_image_cannot_see_shrinks_only_under_the_footprint_term():
    # Two opaque Gaussians in front hide a small one behind them (every pixel stops before
    # it): the image gives the hidden one no gradient, so only the footprint term moves it.
    cam = Camera(width=32, height=32, fx=40.0, fy=40.0, cx=16.0, cy=16.0)
    gs = GaussianSet(
        means=np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.1], [0.0, 0.0, 3.0]], np.float32),
        quats=np.tile(np.array([1.0, 0, 0, 0], np.float32), (3, 1)),
        log_scales=np.log(
            np.array([[1.0, 1.0, 0.01], [1.0, 1.0, 0.01], [0.05, 0.05, 0.01]], np.float32)
        ),
        opacity_logits=np.array([8.0, 8.0, 0.0], np.float32),
        sh_dc=np.array([[1.5, 1.5, 1.5], [1.5, 1.5, 1.5], [-1.0, 0.5, 0.0]], np.float32),
        sh_rest=np.zeros((3, 0, 3), np.float32),
    )
    target = np.clip(render(gs, cam, 0.3), 0, 1).astype(np.float32) * 0.9  # darker: a fit
    for footprint, shrinks in ((0.0, False), (0.01, True)):
        opts = FitOptions(iterations=5, nearby_views=0, antialias=0.0, footprint=footprint)
        out = fit_source_view(gs, target, cam, opts).gaussians
        hidden = out.log_scales[2]
        if shrinks:
            assert np.all(hidden[:2] < gs.log_scales[2, :2] - 0.02)
        else:
            np.testing.assert_array_equal(hidden, gs.log_scales[2])


def test_the_numpy_fit_matches_the_autograd_fit_with_the_footprint_term(example_dir):
    gs, img, cam = _scene(example_dir)
    start = _shifted(gs, 0.2, -0.5)
    opts = FitOptions(iterations=6, footprint=0.05)
    fast = fit_source_view(start, img, cam, opts)
    slow = fit_source_view(start, img, cam, opts, backend="torch")
    np.testing.assert_allclose(fast.psnr_by_iteration, slow.psnr_by_iteration, atol=1e-3)
    assert fast.iteration_kept == slow.iteration_kept
    for k in ("sh_dc", "opacity_logits", "log_scales"):
        np.testing.assert_allclose(
            getattr(fast.gaussians, k), getattr(slow.gaussians, k), atol=1e-4
        )


def _views_around(gs, cam, n=3):
    """``cam`` and ``n - 1`` cameras beside it, each target the set's own render there."""

    cams = [cam, *nearby_cameras(cam, median_depth(gs, cam), n - 1, 0.1)]
    return [FitView(render(gs, c, 0.3).astype(np.float32), c) for c in cams]


def test_several_source_views_are_visited_in_turn_and_all_move_towards_their_targets(
    example_dir,
):
    from phgs_cli.fit import fit_source_views

    gs, _, cam = _scene(example_dir)
    views = _views_around(gs, cam, 3)
    start = _shifted(gs)
    res = fit_source_views(start, views, FitOptions(iterations=12, nearby_views=4), dense=gs)
    # The source views and no views beside them.
    assert res.views == 3
    assert res.iterations_evaluated == [0, 3, 6, 9, 12]
    assert res.iteration_kept == 12  # the last iterate, better over the round
    assert len(res.source_psnr) == 3
    for given, written in res.source_psnr:
        assert written > given + 3.0
    # One source view is the single-view fit, with its views beside it.
    one = fit_source_views(start, views[:1], FitOptions(iterations=4, nearby_views=2), dense=gs)
    assert (one.views, one.source_psnr) == (3, [])


def test_the_first_round_of_several_views_steps_with_gradients_of_the_set_as_given(
    example_dir,
):
    """One round over k views: k Adam steps, each with its view's gradient at the start set
    (a hand-rolled torch.autograd reference), and the judge's errors for the set as given
    are that set's own renders at every view."""
    import torch

    from phgs_cli.fit import fit_source_views
    from phgs_cli.refine.refine import make_renderer, refinable_tensors

    gs, _, cam = _scene(example_dir)
    views = _views_around(gs, cam, 3)
    start = _shifted(gs, 0.2, -0.5)
    rates = (("sh_dc", 0.01), ("opacity_logits", 0.05))
    res = fit_source_views(start, views, FitOptions(iterations=3, rates=rates, footprint=0.0))
    assert res.iteration_kept == 3
    p, sh_rest = refinable_tensors(start)
    fitted = {k: p[k].clone().requires_grad_(True) for k, _ in rates}
    grads = []
    for v in views:
        img = make_renderer(v.camera, sh_rest, 0.3)({**p, **fitted})
        loss = torch.mean((img - torch.from_numpy(v.image)) ** 2)
        grads.append(torch.autograd.grad(loss, list(fitted.values())))
    opt = torch.optim.Adam([{"params": [fitted[k]], "lr": r} for k, r in rates])
    for g in grads:  # every step with a gradient taken before the first step
        for t, gk in zip(fitted.values(), g, strict=True):
            t.grad = gk
        opt.step()
    for k, _ in rates:
        np.testing.assert_allclose(
            getattr(res.gaussians, k), fitted[k].detach().numpy(), rtol=0, atol=2e-5
        )
    for (given, _), v in zip(res.source_psnr, views, strict=True):
        mse = np.mean(np.square(np.clip(render(start, v.camera, 0.3), 0, 1) - v.image))
        assert given == pytest.approx(-10 * np.log10(mse), abs=1e-3)


def test_several_views_never_write_a_set_worse_than_the_unfitted_one(example_dir):
    from phgs_cli.fit import fit_source_views

    gs, _, cam = _scene(example_dir)
    views = _views_around(gs, cam, 2)
    # The set is its own target: any step moves it away, so the unfitted set is written,
    # widened or not.
    for aa in (0.0, 1.0):
        res = fit_source_views(gs, views, FitOptions(iterations=6, antialias=aa, footprint=0.0))
        assert res.gaussians is gs and res.iteration_kept == 0 and res.antialias_px == 0.0
        assert all(a == b for a, b in res.source_psnr)
        np.testing.assert_array_equal(res.render, res.initial_render)
    # Rates so large the steps overshoot: still never worse by the mean over the views.
    wild = FitOptions(
        iterations=6, antialias=0.0, rates=(("sh_dc", 50.0), ("opacity_logits", 50.0))
    )
    res = fit_source_views(_shifted(gs, 0.05, -0.1), views, wild)
    given = np.mean([10 ** (-p / 10) for p, _ in res.source_psnr])
    written = np.mean([10 ** (-q / 10) for _, q in res.source_psnr])
    assert written <= given


def test_several_views_match_between_the_numpy_and_autograd_fits(example_dir):
    from phgs_cli.fit import fit_source_views

    gs, _, cam = _scene(example_dir)
    views = _views_around(gs, cam, 2)
    start = _shifted(gs, 0.2, -0.5)
    opts = FitOptions(iterations=5, antialias=0.0)
    fast = fit_source_views(start, views, opts)
    slow = fit_source_views(start, views, opts, backend="torch")
    assert fast.iteration_kept == slow.iteration_kept == 5
    np.testing.assert_allclose(fast.source_psnr, slow.source_psnr, atol=1e-3)
    for k in ("sh_dc", "opacity_logits", "log_scales"):
        np.testing.assert_allclose(
            getattr(fast.gaussians, k), getattr(slow.gaussians, k), atol=1e-4
        )
