"""Footprints widened to the source pixel: hand-worked scales and opacity, and the fit's use."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from phgs_cli.errors import UsageError
from phgs_cli.evaluate.metrics import psnr_of_mse
from phgs_cli.fit import FitOptions, FitView, fit_source_view, kept_psnr
from phgs_cli.fit.antialias import antialias_width, default_antialias, widen_footprints
from phgs_cli.fit.loop import _Best, _fit_numpy
from phgs_cli.gaussians import GaussianSet, concatenate
from phgs_cli.io.camera import Camera
from phgs_cli.raster import render_image as render
from phgs_cli.reduce.covariance import covariances


def one(means, scales, alpha=0.5, quat=(1.0, 0.0, 0.0, 0.0)):
    n = len(means)
    return GaussianSet(
        means=np.asarray(means, np.float32),
        quats=np.tile(np.asarray(quat, np.float32), (n, 1)),
        log_scales=np.log(np.asarray(scales, np.float32)),
        opacity_logits=np.full(n, math.log(alpha / (1 - alpha)), np.float32),
        sh_dc=np.full((n, 3), 1.0, np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


def _sub_pixel_grid():
    """An 8 x 6 grid of 0.02-wide Gaussians 2 units in front of a 32 x 24 camera (focal 40
    px: each is 0.4 px wide), 3 px apart."""
    cam = Camera(32, 24, 40.0, 40.0, 16.0, 12.0)
    jj, ii = np.meshgrid(np.arange(4, 28, 3) + 0.5, np.arange(4, 20, 3) + 0.5)
    pts = np.stack(
        [(jj.ravel() - 16) / 40 * 2, (ii.ravel() - 12) / 40 * 2, np.full(jj.size, 2.0)], 1
    )
    return one(pts, np.full((len(pts), 3), 0.02), alpha=0.9), cam


def test_a_flat_gaussian_widened_by_half_a_pixel_by_hand():
    # Depth 2, focal 100 px: a pixel is 0.02 wide there, half a pixel 0.01. Scales 0.01, 0.02
    # and 0.001 become sqrt(s^2 + 0.01^2) = 0.014142, 0.022361, 0.010050. The two largest
    # cover 0.01 * 0.02 before and 0.014142 * 0.022361 after: opacity 0.5 * 0.63246.
    cam = Camera(64, 48, 100.0, 100.0, 32.0, 24.0)
    gs = one([[0.1, 0.0, 2.0]], [[0.01, 0.02, 0.001]])
    out = widen_footprints(gs, cam, 0.5)
    np.testing.assert_allclose(np.exp(out.log_scales[0]), [0.014142, 0.022361, 0.010050], rtol=1e-4)
    assert out.opacities[0] == pytest.approx(0.5 * 0.63246, rel=1e-4)
    np.testing.assert_array_equal(out.means, gs.means)


def test_the_widening_adds_an_isotropic_variance_whatever_the_rotation():
    # Camera 1 back from the origin along -z (world_to_camera translates z by +1): a centre
    # at world z = 3 is at depth 4, where 0.5 px of a 200 px focal is 0.01.
    w2c = np.eye(4)
    w2c[2, 3] = 1.0
    cam = Camera(64, 48, 200.0, 200.0, 32.0, 24.0, w2c)
    q = np.array([0.9, 0.3, -0.2, 0.25])
    gs = one([[0.0, 0.0, 3.0]], [[0.05, 0.002, 0.01]], quat=tuple(q / np.linalg.norm(q)))
    out = widen_footprints(gs, cam, 0.5)
    before, after = (
        covariances(gs.quats, gs.log_scales)[0],
        covariances(out.quats, out.log_scales)[0],
    )
    np.testing.assert_allclose(after - before, [1e-4, 0, 0, 1e-4, 0, 1e-4], atol=1e-8)
    assert widen_footprints(gs, cam, 0.0) is gs
    with pytest.raises(UsageError, match="antialias width must be a finite number >= 0"):
        widen_footprints(gs, cam, -1.0)


def test_the_fit_starts_from_the_widened_set_and_never_ends_below_the_set_as_given():
    with pytest.raises(UsageError, match="fit antialias must be 0..4 px"):
        FitOptions(antialias=5.0)
    # A grid of sub-pixel Gaussians matching its own render exactly: a 3 px widening blurs
    # it at the source view more than one iteration can repair, so the set as given is
    # fitted instead and comes back at its own PSNR.
    gs, cam = _sub_pixel_grid()
    truth = render(gs, cam, 0.0).astype(np.float32)
    wide3 = widen_footprints(gs, cam, 3.0)
    widened_start = psnr_of_mse(float(np.mean((render(wide3, cam, 0.0) - truth) ** 2)))
    assert widened_start < 40
    res = fit_source_view(gs, truth, cam, FitOptions(iterations=1, antialias=3.0), 0.0)
    assert (res.antialias_px, res.antialias_dropped) == (0.0, True)
    np.testing.assert_allclose(res.initial_render, truth, atol=1e-6)  # the set as given
    assert res.psnr_by_iteration[0] > 60  # the second fit started from the set as given
    assert kept_psnr(res) == max(res.psnr_by_iteration)
    assert kept_psnr(res) == pytest.approx(
        psnr_of_mse(float(np.mean((res.render - truth) ** 2))), abs=1e-3
    )
    # With a target only a widened set can match, the widened set is iterate 0 and kept.
    wide = widen_footprints(gs, cam, 1.0)
    res = fit_source_view(
        gs, render(wide, cam, 0.0), cam, FitOptions(iterations=2, antialias=1.0), 0.0
    )
    assert (res.antialias_px, res.antialias_dropped) == (1.0, False)
    assert res.psnr_by_iteration[0] > 60  # iterate 0 is the widened set itself
    np.testing.assert_array_equal(res.gaussians.means, gs.means)
    np.testing.assert_allclose(res.gaussians.log_scales, wide.log_scales, atol=0.05)


def test_default_widening_follows_the_keep_ratio():
    # A quarter of the dense file or less: 1 px; more: 0.5 px; asked for: as asked.
    assert default_antialias(0.1) == default_antialias(0.25) == 1.0
    assert default_antialias(0.2501) == default_antialias(0.5) == 0.5
    assert antialias_width(None, 25, 100) == 1.0
    assert antialias_width(None, 26, 100) == 0.5
    assert antialias_width(0.7, 25, 100) == 0.7
    assert antialias_width(0.0, 25, 100) == 0.0
    assert antialias_width(None, 25, None) == 0.5  # no dense set: the ratio is not known


def test_a_dilated_file_is_widened_by_1_px_up_to_half_its_size():
    # eps2d > 0: 1 px up to r = 0.5, 0.5 px above; no dilation or none known: 1 px up to
    # a quarter only.
    assert default_antialias(0.5, 0.3) == default_antialias(0.26, 0.3) == 1.0
    assert default_antialias(0.5001, 0.3) == 0.5
    assert default_antialias(0.26, 0.0) == default_antialias(0.26) == 0.5
    assert antialias_width(None, 50, 100, 0.3) == 1.0
    assert antialias_width(None, 51, 100, 0.3) == 0.5


def test_a_file_without_dilation_is_not_widened_above_half_its_size():
    # eps2d 0 and more than half the dense file kept: none; at half or below, or on a
    # dilated file, or with no dilation known, the keep ratio's default; asked for: as asked.
    assert default_antialias(0.5001, 0.0) == default_antialias(0.75, 0.0) == 0.0
    assert default_antialias(0.5, 0.0) == 0.5 and default_antialias(0.25, 0.0) == 1.0
    assert default_antialias(0.75, 0.3) == default_antialias(0.75) == 0.5
    assert antialias_width(None, 51, 100, 0.0) == 0.0
    assert antialias_width(None, 50, 100, 0.0) == 0.5
    assert antialias_width(0.5, 51, 100, 0.0) == 0.5
    assert antialias_width(None, 51, None, 0.0) == 0.5  # no dense set: the ratio is not known


def test_the_unwidened_default_is_the_fit_a_dropped_widening_falls_back_to():
    # Sub-pixel Gaussians matching their own render at eps2d 0, three quarters of the dense
    # file: the default fits the set as given, what a widening asked for and dropped (3 px
    # blurs the source view beyond repair) falls back to, Gaussian for Gaussian.
    gs, cam = _sub_pixel_grid()
    truth = render(gs, cam, 0.0).astype(np.float32)
    dense = concatenate([gs, gs, gs, gs]).subset(np.arange(len(gs) * 4 // 3))
    opts = FitOptions(iterations=3, nearby_views=2)
    plain = fit_source_view(gs, truth, cam, opts, 0.0, dense=dense)
    assert (plain.antialias_px, plain.antialias_tried, plain.antialias_dropped) == (0, 0, False)
    dropped = fit_source_view(gs, truth, cam, replace(opts, antialias=3.0), 0.0, dense=dense)
    assert (dropped.antialias_px, dropped.antialias_dropped) == (0.0, True)
    for name in ("log_scales", "opacity_logits", "sh_dc"):
        np.testing.assert_array_equal(
            getattr(plain.gaussians, name), getattr(dropped.gaussians, name)
        )


def test_the_fit_widens_a_coarse_set_by_the_keep_ratios_default():
    # The fit's target is the dense set's own 1 px widening at the source view: the widened
    # start matches it, so the 1 px widening the keep ratio asks for is kept (and a 0.5 px
    # one, which a larger remainder gets, would not reach it).
    gs, cam = _sub_pixel_grid()
    target = render(widen_footprints(gs, cam, 1.0), cam, 0.0).astype(np.float32)
    opts = FitOptions(iterations=2, nearby_views=0)
    dense = concatenate([gs, gs, gs, gs])  # gs is a quarter of it
    res = fit_source_view(gs, target, cam, opts, 0.0, dense=dense)
    assert (res.antialias_px, res.antialias_dropped) == (1.0, False)
    assert res.psnr_by_iteration[0] > 60
    res = fit_source_view(gs, target, cam, opts, 0.0, dense=concatenate([gs, gs, gs]))
    assert res.antialias_px == 0.5


def _track(history, evaluated):
    track = _Best()
    track.history, track.evaluated = list(history), list(evaluated)
    return track


def test_a_fit_that_cannot_reach_the_floor_by_the_shrinking_gains_bound():
    # Evaluated at 0, 5, 10 of 20: two evaluations left (15, 20). Best 27.5, last gain 0.6:
    # at most 27.5 + 2 * 0.6 = 28.7 dB by the end.
    track = _track([26.0, 26.9, 27.5], [0, 5, 10])
    assert track.cannot_reach(28.71, 20, 10)
    assert not track.cannot_reach(28.69, 20, 10)
    assert not track.cannot_reach(None, 20, 10)
    # At 15, one evaluation left: 28.0 + 0.5 = 28.5.
    track = _track([26.0, 26.9, 27.5, 28.0], [0, 5, 10, 15])
    assert track.cannot_reach(28.51, 20, 15) and not track.cannot_reach(28.49, 20, 15)
    # Fewer than three evaluations, a gain that is not positive, none left, a non-finite one.
    assert not _track([26.0, 26.9], [0, 5]).cannot_reach(40.0, 20, 5)
    assert not _track([26.0, 27.5, 27.5], [0, 5, 10]).cannot_reach(40.0, 20, 10)
    assert not _track([26.0, 27.5, 27.0], [0, 5, 10]).cannot_reach(40.0, 20, 10)
    assert not _track([26.0, 26.9, 27.5], [0, 5, 20]).cannot_reach(40.0, 20, 20)
    assert not _track([26.0, float("nan"), 27.5], [0, 5, 10]).cannot_reach(40.0, 20, 10)
    # Evaluated every step (the source view alone): 10 evaluations left at step 10.
    track = _track([20.0, 20.5, 20.6], [8, 9, 10])
    assert track.cannot_reach(21.61, 20, 10) and not track.cannot_reach(21.59, 20, 10)


def test_a_widened_fit_below_reach_stops_and_the_set_as_given_is_fitted():
    # The 3 px widening of sub-pixel Gaussians, fitted to their own render: the widened run
    # stops at its third source-view evaluation, and the result is the fit of the set as
    # given, as with no bound at all.
    gs, cam = _sub_pixel_grid()
    truth = render(gs, cam, 0.0).astype(np.float32)
    wide = widen_footprints(gs, cam, 3.0)
    opts = FitOptions(iterations=8, nearby_views=0, antialias=3.0)
    views = [FitView(truth, cam)]
    bounded = _fit_numpy(wide, views, opts, 0.0, None, floor=100.0)
    full = _fit_numpy(wide, views, opts, 0.0, None)
    assert bounded.iterations_evaluated == [0, 1, 2]
    assert full.iterations_evaluated == list(range(9))
    assert max(full.psnr_by_iteration) < 100.0
    res = fit_source_view(gs, truth, cam, opts, 0.0)
    assert (res.antialias_px, res.antialias_dropped) == (0.0, True)
    plain = _fit_numpy(gs, views, replace(opts, antialias=0.0), 0.0, None)
    np.testing.assert_array_equal(res.gaussians.log_scales, plain.gaussians.log_scales)
