"""Which Gaussians no view shows: hand-built cases, a Python replay, renders bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from phgs_cli.fit import FitOptions, fit_views, median_depth, nearby_cameras, nearby_views_for
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera, load_camera
from phgs_cli.io.image import load_image
from phgs_cli.io.ply import read_gaussians
from phgs_cli.raster import consts
from phgs_cli.raster.numpy_api import Settings, forward_numpy, gaussian_arrays
from phgs_cli.raster.project import CA, CB, CC, MX, MY, OP
from phgs_cli.raster.visibility import pixel_enders, unseen_in

CAM = Camera(width=32, height=32, fx=40.0, fy=40.0, cx=16.0, cy=16.0)


def _set(means, sigmas, opacities) -> GaussianSet:
    n = len(means)
    op = np.array(opacities, np.float64)
    shade = np.arange(1, n + 1, dtype=np.float32)[:, None]  # a different colour each
    return GaussianSet(
        means=np.array(means, np.float32),
        quats=np.tile(np.array([1.0, 0, 0, 0], np.float32), (n, 1)),
        log_scales=np.log(np.array([[s, s, s] for s in sigmas], np.float32)),
        opacity_logits=np.log(op / (1 - op)).astype(np.float32),
        sh_dc=np.array([[0.5, -0.5, 1.0]], np.float32) * shade,
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


def _at_pixel(u, v, z):
    """The point at depth z that CAM sees at pixel coordinate (u, v)."""
    return [(u - 16) / 40 * z, (v - 16) / 40 * z, z]


def _render(gs, cam, eps2d):
    s = Settings.make(cam, gs.sh_degree, eps2d, consts.NEAR, consts.FAR)
    return forward_numpy(*gaussian_arrays(gs), s)


def _shrunk(gs, which, factor=0.25):
    log_scales = gs.log_scales.copy()
    log_scales[which] += np.float32(np.log(factor))
    return replace(gs, log_scales=log_scales)


def _same_images(a, b):
    for key in ("color", "trans", "depth"):
        np.testing.assert_array_equal(a[key], b[key])


def test_a_gaussian_hidden_behind_three_walls_is_unseen_and_one_off_screen_is_not():
    # Three near-opaque walls stop every pixel around their centre; the small Gaussian
    # behind them draws nothing. The last one lies outside the frustum: culled, not unseen.
    gs = _set(
        [[0, 0, 2.0], [0, 0, 2.05], [0, 0, 2.1], _at_pixel(19, 16, 3.2), [5, 0, 1.0]],
        [1, 1, 1, 0.5 * 3.2 / 40, 0.1],
        [0.9997] * 3 + [0.9, 0.9],
    )
    out = _render(gs, CAM, 0.0)
    assert out["weight_sum"][3] == 0 and out["radii"][3, 0] > 0
    assert out["radii"][4, 0] == 0
    np.testing.assert_array_equal(unseen_in(gs, [CAM], 0.0), [False, False, False, True, False])
    _same_images(out, _render(_shrunk(gs, 3), CAM, 0.0))


def test_a_gaussian_that_ends_a_pixel_without_drawing_counts_as_shown():
    # Behind a wall that leaves 1e-3 of the light, a sub-pixel Gaussian with alpha 0.98 at
    # one pixel would take it to 2e-5 <= 1e-4: gsplat ends the pixel there and draws nothing
    # of it (zero weight), yet shrunk it would draw, over the Gaussian behind it.
    gs = _set(
        [[0, 0, 2.0], _at_pixel(16.55, 16.5, 2.5), [0, 0, 3.0]],
        [1.0, 0.25 * 2.5 / 40, 0.3],
        [0.9997, 0.9997, 0.5],
    )
    out = _render(gs, CAM, 0.0)
    assert out["weight_sum"][1] == 0 and out["radii"][1, 0] > 0
    assert not unseen_in(gs, [CAM], 0.0).any()
    shrunk = _render(_shrunk(gs, 1), CAM, 0.0)
    assert (shrunk["color"] != out["color"]).any()


def _enders_by_hand(out, width, height) -> set[int]:
    """The rule of ``pixel_enders``, one pixel at a time in numpy float32: the first entry
    after the last contributor whose alpha passes the test and would take the pixel's final
    transmittance to T_MIN (each bar lowered a thousandth)."""
    proj, offsets, ids, last = out["proj"], out["offsets"], out["ids"], out["last"]
    tiles_x = (width + consts.TILE - 1) // consts.TILE
    found = set()
    f32 = np.float32
    for t in range(len(offsets) - 1):
        x0, y0 = (t % tiles_x) * consts.TILE, (t // tiles_x) * consts.TILE
        for yy in range(y0, min(y0 + consts.TILE, height)):
            for xx in range(x0, min(x0 + consts.TILE, width)):
                stop = f32(1) - f32(consts.T_MIN * (1 + 1e-3)) / out["trans"][yy, xx]
                need = max(f32(consts.ALPHA_MIN * (1 - 1e-3)), stop)
                for k in range(offsets[t] + last[yy, xx] + 1, offsets[t + 1]):
                    g = ids[k]
                    dx, dy = f32(xx) + f32(0.5) - proj[g, MX], f32(yy) + f32(0.5) - proj[g, MY]
                    sigma = f32(0.5) * (proj[g, CA] * dx * dx + proj[g, CC] * dy * dy)
                    sigma += proj[g, CB] * dx * dy
                    alpha = min(f32(consts.ALPHA_MAX), proj[g, OP] * np.exp(-sigma))
                    if sigma >= f32(-1e-6) and alpha >= need:
                        found.add(int(g))
                        break
    return found


def test_the_ender_kernel_matches_a_python_replay(example_dir):
    gs = read_gaussians(example_dir / "dense.ply")
    gs = gs.subset(np.arange(0, len(gs), 4))
    cam = load_camera(example_dir / "camera.json").scaled_to(72, 48)
    out = _render(gs, cam, 0.3)
    ends = np.zeros(len(out["order"]), np.uint8)
    pixel_enders(out["proj"], out["offsets"], out["ids"], 72, 48, out["last"], out["trans"], ends)
    expected = _enders_by_hand(out, 72, 48)
    assert len(expected) > 10
    assert set(np.flatnonzero(ends).tolist()) == expected


def test_shrinking_what_the_fit_views_never_show_leaves_each_of_them_bit_for_bit(example_dir):
    gs = read_gaussians(example_dir / "dense.ply")
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    n = nearby_views_for(FitOptions(), 0.3)  # the fit's views beside a dilated file
    cams = [cam, *nearby_cameras(cam, median_depth(gs, cam), n, FitOptions().baseline)]
    unseen = unseen_in(gs, cams, 0.3)
    assert unseen.sum() > 0.05 * len(gs)  # a two-layer backbone file hides many
    small = _shrunk(gs, unseen)
    for c in cams:
        _same_images(_render(gs, c, 0.3), _render(small, c, 0.3))
    # The views are the fit's own: the same cameras as fit_views builds.
    views = fit_views(gs, img, cam, FitOptions(), 0.3)
    for v, c in zip(views, cams, strict=True):
        np.testing.assert_array_equal(v.camera.world_to_camera, c.world_to_camera)


def test_the_renders_beside_the_mask_are_render_colors_images(example_dir):
    # The several-view fit judges its result from these renders instead of rendering again.
    from phgs_cli.raster.numpy_api import render_colors, render_numpy
    from phgs_cli.raster.visibility import renders_and_unseen
    from phgs_cli.views.derived import orbit_cameras, principal_frame

    gs = read_gaussians(example_dir / "dense.ply")
    gs = gs.subset(np.arange(0, len(gs), 3))
    cam = load_camera(example_dir / "camera.json").scaled_to(96, 64)
    centre = np.median(gs.means, axis=0).astype(np.float64)
    orbit, _ = orbit_cameras(centre, 1.0, principal_frame(gs.means.astype(np.float64), centre),
                             3, 48)  # fmt: skip
    cams = [cam, *nearby_cameras(cam, median_depth(gs, cam), 2, 0.1), *orbit]
    renders, unseen = renders_and_unseen(gs, cams, 0.3)
    for got, want in zip(renders, render_colors(gs, cams, 0.3), strict=True):
        np.testing.assert_array_equal(got, want)
    assert 0 < unseen.sum() < len(gs)
    # Both reuse one set of buffers over views of two sizes; a render on its own, with new
    # arrays, is the same image.
    assert {c.width for c in cams} == {96, 48}
    for got, c in zip(renders, cams, strict=True):
        np.testing.assert_array_equal(got, render_numpy(gs, c, eps2d=0.3))
