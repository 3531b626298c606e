"""Cameras derived from the Gaussians alone (phgs_cli.views.derived).

Grids are built here by hand from a known camera (each pixel's ray times a depth) in the layouts
backbones write; the generator's Flash3D-style scene and the real trained donut check the
rules on files that were not built for them.
"""

from __future__ import annotations

import numpy as np
import pytest

from phgs_cli.io.camera import Camera
from phgs_cli.views import derive_views, detect_grid

CAM = Camera(24, 12, 15.0, 15.0, 12.0, 6.0)


def grid_means(cam: Camera, us, vs, depth) -> np.ndarray:
    """[M, 3] points at ``depth`` [M] along the rays of image points ``(us, vs)`` [M]."""
    return np.stack([(us - cam.cx) / cam.fx * depth, (vs - cam.cy) / cam.fy * depth, depth], axis=1)


def pixel_grid(cam: Camera, pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
    jj, ii = np.meshgrid(np.arange(cam.width + 2 * pad), np.arange(cam.height + 2 * pad))
    return (jj + 0.5 - pad).ravel(), (ii + 0.5 - pad).ravel()


def layers(cam, us, vs, k, seed=0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [grid_means(cam, us, vs, rng.uniform(1.0, 4.0, len(us))) for _ in range(k)]


def assert_camera(got: Camera, want: Camera, rtol=1e-6):
    assert (got.width, got.height) == (want.width, want.height)
    assert np.allclose(
        [got.fx, got.fy, got.cx, got.cy], [want.fx, want.fy, want.cx, want.cy], rtol=rtol
    )
    assert np.array_equal(got.world_to_camera, np.eye(4))


def test_layer_major_grid_gives_its_camera():
    us, vs = pixel_grid(CAM)
    fit = detect_grid(np.concatenate(layers(CAM, us, vs, 2)))
    assert fit is not None
    assert_camera(fit.camera, CAM)
    assert (fit.rows, fit.cols, fit.blocks, fit.interleave, fit.fitted_blocks) == (12, 24, 2, 1, 2)


def test_pixel_major_grid_gives_its_camera():
    us, vs = pixel_grid(CAM)
    means = np.stack(layers(CAM, us, vs, 3), axis=1).reshape(-1, 3)  # (h, w, k) order
    fit = detect_grid(means)
    assert fit is not None
    assert_camera(fit.camera, CAM)
    assert (fit.blocks, fit.interleave) == (1, 3)


def test_padded_grid_gives_a_camera_over_the_padding():
    us, vs = pixel_grid(CAM, pad=5)
    fit = detect_grid(np.concatenate(layers(CAM, us, vs, 2)))
    padded = Camera(CAM.width + 10, CAM.height + 10, CAM.fx, CAM.fy, CAM.cx + 5, CAM.cy + 5)
    assert_camera(fit.camera, padded)


def test_stretched_grid_gets_the_photos_aspect_ratio():
    # SHARP's layout: a square grid of n x n cells over a 24 x 12 photo.
    n = 16
    jj, ii = np.meshgrid(np.arange(n), np.arange(n))
    us, vs = ((jj + 0.5) * CAM.width / n).ravel(), ((ii + 0.5) * CAM.height / n).ravel()
    fit = detect_grid(np.concatenate(layers(CAM, us, vs, 2)))
    assert_camera(fit.camera, CAM.scaled_to(16, 8))


def test_a_few_gaussians_off_their_rays_still_make_a_grid():
    us, vs = pixel_grid(CAM, pad=2)
    means = np.concatenate(layers(CAM, us, vs, 2))
    rng = np.random.default_rng(1)
    moved = rng.choice(len(means), len(means) // 20, replace=False)
    means[moved] += rng.normal(0, 0.5, (len(moved), 3))
    fit = detect_grid(means)
    assert fit is not None and fit.share < 1.0
    padded = Camera(CAM.width + 4, CAM.height + 4, CAM.fx, CAM.fy, CAM.cx + 2, CAM.cy + 2)
    assert_camera(fit.camera, padded, rtol=1e-3)


def test_two_views_concatenated_give_the_first_views_camera():
    us, vs = pixel_grid(CAM)
    (first,) = layers(CAM, us, vs, 1)
    (second,) = layers(CAM, us, vs, 1, seed=4)
    # The second view's grid in the first one's frame: turned 10 degrees, moved sideways.
    t = np.radians(10)
    rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    views = derive_views(np.concatenate([first, second @ rot.T + [0.3, 0, 0]]))
    assert views.source == "grid"
    assert_camera(views[0].camera, CAM)
    assert "2 blocks of cells, 1 on the first block's rays" in views.notes[0]


def test_reordered_or_mirrored_files_are_no_grid():
    us, vs = pixel_grid(CAM)
    means = np.concatenate(layers(CAM, us, vs, 2))
    rng = np.random.default_rng(2)
    assert detect_grid(means[rng.permutation(len(means))]) is None
    mirrored = means.reshape(2, CAM.height, CAM.width, 3)[:, :, ::-1].reshape(-1, 3)
    assert detect_grid(mirrored) is None
    # Half the rows swapped at random: the rays no longer follow the order.
    half = means.copy()
    idx = rng.choice(len(half), len(half) // 2, replace=False)
    half[idx] = half[rng.permutation(idx)]
    assert detect_grid(half) is None


def project_inside(cam: Camera, pts: np.ndarray) -> np.ndarray:
    u, v, z = cam.project(pts)
    return (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)


def test_reordered_backbone_file_gets_a_camera_at_the_origin():
    us, vs = pixel_grid(CAM)
    means = np.concatenate(layers(CAM, us, vs, 2))
    views = derive_views(means[np.random.default_rng(3).permutation(len(means))], size=64)
    assert views.source == "origin"
    (view,) = views
    assert np.array_equal(view.camera.world_to_camera, np.eye(4))
    assert max(view.camera.width, view.camera.height) == 64
    # The field of view is the one the points fill: the photo's, 24 x 12 at fx 15.
    assert np.isclose(view.camera.width / view.camera.fx, CAM.width / CAM.fx, rtol=0.1)
    assert project_inside(view.camera, means).mean() > 0.95


def torus(centre, n=4000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t, p = rng.uniform(0, 2 * np.pi, (2, n))
    r = 1.0 + 0.3 * np.cos(p)
    return np.stack([r * np.cos(t), r * np.sin(t), 0.3 * np.sin(p)], axis=1) + centre


def test_object_gets_cameras_around_it_that_see_all_of_it():
    centre = np.array([2.0, -1.0, -6.0])
    pts = torus(centre)
    views = derive_views(pts, size=128)
    assert views.source == "orbit" and len(views) == 6
    middle = np.median(pts, axis=0)
    dists = [np.linalg.norm(v.centre - middle) for v in views]
    assert np.allclose(dists, dists[0], rtol=1e-9) and dists[0] > 1.3
    dirs = np.array([v.direction for v in views])
    cos = dirs @ dirs.T - 2 * np.eye(6)
    assert cos.max() < np.cos(np.radians(30))  # spread out, no two alike
    for v in views:
        u, w, _ = v.camera.project(middle[None])
        assert np.allclose([u[0], w[0]], [64, 64])  # each looks at the centre
        assert project_inside(v.camera, pts).mean() > 0.95
    # At the default size (512) orbit cameras are 448 px square; a smaller size is kept.
    sides = {(v.camera.width, v.camera.height) for v in derive_views(pts)}
    assert sides == {(448, 448)}
    assert derive_views(pts, size=300)[0].camera.width == 300


def test_a_large_object_is_judged_on_a_sample():
    pts = torus(np.array([0.0, 0.0, -4.0]), n=260_000, seed=5)
    views = derive_views(pts, size=64)
    assert views.source == "orbit"
    for v in views:
        assert project_inside(v.camera, pts).mean() > 0.95


def box_walls(centre, size, n=6000, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.where(rng.random(n) < 0.5, -0.5, 0.5)
    return pts * np.asarray(size) + centre


def test_room_gets_cameras_inside_looking_out_that_see_every_wall():
    centre = np.array([10.0, -3.0, -20.0])
    pts = box_walls(centre, [6.0, 4.0, 5.0])
    views = derive_views(pts, size=64)
    assert views.source == "inside" and len(views) == 6
    for v in views:
        assert np.allclose(v.centre, centre, atol=0.2)
    seen = np.zeros(len(pts), bool)
    for v in views:
        seen |= project_inside(v.camera, pts)
    assert seen.mean() > 0.99


def test_no_view_for_too_few_or_coincident_gaussians():
    few = derive_views(np.random.default_rng(0).normal(size=(10, 3)))
    assert few.source == "none" and len(few) == 0
    assert few.notes == (
        "no view derived: only 10 Gaussians with finite centres (at least 16 needed)",
    )
    same = derive_views(np.full((100, 3), 0.25))
    assert same.source == "none" and "span no volume" in same.notes[0]
    nan = np.full((1000, 3), np.nan)
    nan[:20] = np.random.default_rng(1).normal(size=(20, 3))
    assert derive_views(nan).source != "none"


@pytest.fixture(scope="module")
def flash3d_scene(tmp_path_factory):
    from phgs_cli.synth.generate import generate_scene

    out = tmp_path_factory.mktemp("views_synth") / "s"
    generate_scene(out, 5, size=(32, 48), n_targets=1, fit_steps=0)
    return out


def test_generated_flash3d_scene_gives_its_padded_camera(flash3d_scene):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.ply.gaussian_io import read_gaussians

    cam = load_camera(flash3d_scene / "camera.json")
    means = read_gaussians(flash3d_scene / "dense.ply").means
    views = derive_views(means)
    assert views.source == "grid"
    # The generator's Flash3D grid pads the photo by 32 cells on each side (its docstring).
    padded = Camera(cam.width + 64, cam.height + 64, cam.fx, cam.fy, cam.cx + 32, cam.cy + 32)
    assert_camera(views[0].camera, padded, rtol=1e-5)


def test_trained_donut_gets_cameras_around_it(shared_data):
    from phgs_cli.io.ply.gaussian_io import read_gaussians

    path = shared_data / "3dgs_donut_v3dg" / "fused.ply"
    if not path.exists():
        pytest.skip("3dgs_donut_v3dg is not in shared/data")
    means = read_gaussians(path).means
    views = derive_views(means, size=128)
    assert views.source == "orbit"
    for v in views:
        assert project_inside(v.camera, means).mean() > 0.9


def test_trained_scene_excerpt_gets_views(shared_data):
    from phgs_cli.io.ply.gaussian_io import read_gaussians

    path = shared_data / "3dgs_train1000_loadersgl" / "train-1000.ply"
    if not path.exists():
        pytest.skip("3dgs_train1000_loadersgl is not in shared/data")
    views = derive_views(read_gaussians(path).means, size=64)
    assert views.source in ("orbit", "inside") and len(views) > 0
