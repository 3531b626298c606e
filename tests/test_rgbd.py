"""Gaussian grids from RGB-D frames (phgs_cli.synth.rgbd): hand-computed cases and real frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from phgs_cli.gaussians import SH_C0
from phgs_cli.io.camera import Camera
from phgs_cli.raster import render_image
from phgs_cli.synth.backbone import BackboneStyle
from phgs_cli.synth.rgbd import (
    depth_normals,
    fill_depth,
    load_7scenes_frame,
    load_slambook_clip,
    move_gaussians,
    pose_from_quaternion,
    relative_world_to_camera,
    rgbd_gaussians,
    rgbd_sharp_gaussians,
)

CAM = Camera(12, 8, 10.0, 10.0, 6.0, 4.0)
EXACT = BackboneStyle(depth_jitter=0.0, depth_edge_blur=0.0)  # layer 0 on the measured depth


def test_fill_depth_fills_a_hole_in_a_plane_with_its_depth():
    depth = np.full((20, 30), 2.5)
    depth[8:12, 10:14] = 0
    filled = fill_depth(depth)
    assert np.allclose(filled, 2.5, rtol=1e-5)
    assert filled[0, 0] == 2.5  # measured pixels are kept exactly


def test_fill_depth_refuses_an_almost_empty_map():
    depth = np.zeros((20, 30))
    depth[0, 0] = 1.0
    with pytest.raises(ValueError, match=r"only 0.2% of the pixels have a depth"):
        fill_depth(depth)


def test_depth_normals_of_planes():
    jj, ii = np.meshgrid(np.arange(9.0), np.arange(7.0))
    # A fronto-parallel plane z = 2: normal (0, 0, -1), towards the camera.
    pts = np.stack([jj * 0.1, ii * 0.1, np.full_like(jj, 2.0)], axis=2)
    assert np.allclose(depth_normals(pts), [0, 0, -1])
    # z = 2 + 0.5 x: a normal along (0.5, 0, -1), again the side facing the origin.
    pts = np.stack([jj * 0.1, ii * 0.1, 2.0 + 0.05 * jj], axis=2)
    assert np.allclose(depth_normals(pts), np.array([0.5, 0, -1]) / np.sqrt(1.25))


def test_layer_zero_sits_on_the_measured_depth_with_the_pixel_colours():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 3.0, (8, 12))
    image = rng.uniform(0, 1, (8, 12, 3))
    gs = rgbd_gaussians(image, depth, CAM, np.random.default_rng(1), pad=0, style=EXACT)
    assert len(gs) == 2 * 8 * 12
    ii, jj = np.mgrid[0:8, 0:12]
    x = (jj + 0.5 - CAM.cx) / CAM.fx * depth
    y = (ii + 0.5 - CAM.cy) / CAM.fy * depth
    expect = np.stack([x, y, depth], axis=2).reshape(-1, 3)
    assert np.allclose(gs.means[:96], expect, rtol=1e-6, atol=1e-6)
    assert np.allclose(gs.sh_dc[:96] * SH_C0 + 0.5, image.reshape(-1, 3), atol=1e-6)
    ratio = gs.means[96:, 2] / gs.means[:96, 2]  # layer 1: a duplicate just behind
    assert ratio.min() >= 1.005 - 1e-6 and ratio.max() <= 1.04 + 1e-6
    # Scales from the pixel footprint: the smallest tangential sigma ~1.6 px at its depth.
    foot = np.exp(gs.log_scales[:96, 1]) * CAM.fx / depth.ravel()
    assert 1.2 < np.median(foot) < 2.0
    assert gs.sh_rest.shape == (192, 3, 3)


def test_the_padded_border_carries_the_edge_depth_outward():
    depth = np.tile(np.linspace(1.0, 2.0, 12), (8, 1))
    depth[3, 5] = 0  # a hole
    img = np.full((8, 12, 3), 0.5)
    gs = rgbd_gaussians(img, depth, CAM, np.random.default_rng(0), pad=2, style=EXACT)
    z = gs.means[: 12 * 16, 2].reshape(12, 16)
    assert np.allclose(z[:, 0], 1.0) and np.allclose(z[:, -1], 2.0)
    assert np.allclose(z[2:-2, 2:-2][3, 5], depth[3, 4:7:2].mean(), rtol=0.05)


def test_default_depth_has_the_simulated_backbones_per_gaussian_jitter():
    depth = np.full((40, 60), 2.0)  # a plane: the edge blur leaves it as it is
    cam = Camera(60, 40, 50.0, 50.0, 30.0, 20.0)
    gs = rgbd_gaussians(np.full((40, 60, 3), 0.5), depth, cam, np.random.default_rng(0), pad=0)
    rel = np.log(gs.means[:2400, 2] / 2.0)
    assert abs(rel.mean()) < 0.002 and 0.013 < rel.std() < 0.017  # BackboneStyle: 1.5%
    ii, jj = np.mgrid[0:40, 0:60]  # still on the pixels' rays
    assert np.allclose(gs.means[:2400, 0] / gs.means[:2400, 2], ((jj + 0.5 - 30) / 50).ravel())


def test_sharp_cells_sample_depth_and_colour_below_the_pixel():
    # 24 x 24 cells over the 12 x 8 image: cell (r, c) has its centre at pixel coordinates
    # u = (c + 0.5) / 2, v = (r + 0.5) / 3 and takes the depth of the pixel it falls in.
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 3.0, (8, 12))
    image = np.full((8, 12, 3), 0.25)
    gs = rgbd_sharp_gaussians(image, depth, CAM, np.random.default_rng(1), style=EXACT, grid=24)
    m = 24 * 24
    assert len(gs) == 2 * m and gs.layout == "sharp" and gs.sh_rest.shape == (2 * m, 0, 3)
    r, c = np.mgrid[0:24, 0:24]
    u, v = (c + 0.5) * 12 / 24, (r + 0.5) * 8 / 24
    z = depth[np.floor(v).astype(int), np.floor(u).astype(int)].ravel()
    expect = np.stack([(u.ravel() - CAM.cx) / CAM.fx * z, (v.ravel() - CAM.cy) / CAM.fy * z, z], 1)
    assert np.allclose(gs.means[:m], expect, rtol=1e-5, atol=1e-6)
    assert np.allclose(gs.sh_dc[:m] * SH_C0 + 0.5, 0.25, atol=1e-6)
    # Footprints scale with the cell (0.41 px here), not the pixel: ~1.6 cells.
    cell = np.sqrt(12 * 8) / 24
    foot = np.exp(gs.log_scales[:m, 1]) * CAM.fx / z / cell
    assert 1.2 < np.median(foot) < 2.0
    assert gs.header is not None


def test_sizes_must_agree():
    with pytest.raises(ValueError, match="must have the same size"):
        rgbd_gaussians(np.zeros((8, 10, 3)), np.ones((8, 12)), CAM, np.random.default_rng(0))


def test_real_frames_poses_map_depth_between_views(shared_data):
    """7-Scenes poses are camera-to-world: source depth re-projected into a frame 100 later
    lands on that frame's measured depth (SOURCE.md: 8-18 mm), the inverse reading does not."""
    clip = shared_data / "7scenes_redkitchen" / "frames"
    img, d0, c2w0 = load_7scenes_frame(clip / "frame-000000")
    _, d1, c2w1 = load_7scenes_frame(clip / "frame-000100")
    assert img.shape == (480, 640, 3) and d0.shape == (480, 640)
    k = np.loadtxt(shared_data / "7scenes_redkitchen" / "camera-intrinsics.txt")
    w2c = relative_world_to_camera(c2w0, c2w1)
    assert _depth_residual(d0, d1, k, w2c) < 0.03
    assert _depth_residual(d0, d1, k, np.linalg.inv(w2c)) > 0.1


def _depth_residual(d0, d1, k, w2c):
    """Median |depth| difference where frame 0's depth, moved by ``w2c``, lands in frame 1."""
    h, w = d0.shape
    ii, jj = np.nonzero(d0[::4, ::4])
    ii, jj = ii * 4, jj * 4
    z = d0[ii, jj]
    pts = np.stack([(jj + 0.5 - k[0, 2]) / k[0, 0] * z, (ii + 0.5 - k[1, 2]) / k[1, 1] * z, z])
    q = w2c[:3, :3] @ pts + w2c[:3, 3:]
    u = np.floor(k[0, 0] * q[0] / q[2] + k[0, 2]).astype(int)
    v = np.floor(k[1, 1] * q[1] / q[2] + k[1, 2]).astype(int)
    ok = (q[2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    meas = d1[v[ok], u[ok]]
    return np.median(np.abs(meas[meas > 0] - q[2][ok][meas > 0]))


def test_load_7scenes_frame_names_a_missing_file(tmp_path):
    with pytest.raises(ValueError, match="no readable colour image or 16-bit depth PNG"):
        load_7scenes_frame(tmp_path / "frame-000000")


def test_pose_from_quaternion_hand_cases():
    # 90 degrees about z: x -> y, y -> -x; the quaternion need not be unit.
    s = np.sqrt(0.5)
    m = pose_from_quaternion([1.0, 2.0, 3.0], [0.0, 0.0, 2 * s, 2 * s])
    np.testing.assert_allclose(m[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_array_equal(m[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(m[3], [0, 0, 0, 1])
    # 180 degrees about x: y -> -y, z -> -z.
    np.testing.assert_allclose(
        pose_from_quaternion([0, 0, 0], [1.0, 0, 0, 0])[:3, :3], np.diag([1.0, -1, -1]), atol=1e-12
    )


def _slambook_folder(root, n=2, columns=7):
    import cv2

    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(1, n + 1):
        bgr = np.zeros((4, 6, 3), np.uint8)
        bgr[..., 2] = 255  # red in OpenCV's BGR order
        cv2.imwrite(str(root / "color" / f"{i}.png"), bgr)
        cv2.imwrite(str(root / "depth" / f"{i}.pgm"), np.full((4, 6), 1500 * i, np.uint16))
    rows = [[0.5 * i, 0, 0, 0, 0, 0, 1][:columns] for i in range(n)]
    np.savetxt(root / "pose.txt", rows)


def test_load_slambook_clip_reads_colour_depth_and_poses(tmp_path):
    _slambook_folder(tmp_path)
    frames = load_slambook_clip(tmp_path)
    assert len(frames) == 2
    (rgb, depth, c2w), (_, depth2, c2w2) = frames
    np.testing.assert_array_equal(rgb[0, 0], [1.0, 0.0, 0.0])
    assert depth.shape == (4, 6) and np.all(depth == 1.5) and np.all(depth2 == 3.0)
    np.testing.assert_array_equal(c2w, np.eye(4))
    np.testing.assert_array_equal(c2w2[:3, 3], [0.5, 0, 0])


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("depth", "frame 2: no readable color/2.png or 16-bit depth/2.pgm"),
        ("columns", "pose.txt: 6 columns, expected 7"),
        ("pose", "pose.txt: missing or not numbers"),
    ],
)
def test_load_slambook_clip_names_what_is_wrong(tmp_path, damage, message):
    _slambook_folder(tmp_path, columns=6 if damage == "columns" else 7)
    if damage == "depth":
        (tmp_path / "depth" / "2.pgm").unlink()
    if damage == "pose":
        (tmp_path / "pose.txt").unlink()
    with pytest.raises(ValueError, match=message):
        load_slambook_clip(tmp_path)


def test_slambook_poses_are_camera_to_world(shared_data):
    """SOURCE.md: read as camera-to-world the median depth residual between frames is 7-19 cm,
    read as world-to-camera 1.0-1.7 m (the repo's intrinsics 518 / 519 / 325.5 / 253.5)."""
    frames = load_slambook_clip(shared_data / "slambook2_rgbd5")
    assert len(frames) == 5 and frames[0][0].shape == (480, 640, 3)
    (_, d0, c2w0), (_, d1, c2w1) = frames[0], frames[1]
    k = np.array([[518.0, 0, 325.5], [0, 519.0, 253.5], [0, 0, 1]])
    w2c = relative_world_to_camera(c2w0, c2w1)
    assert _depth_residual(d0, d1, k, w2c) < 0.25
    assert _depth_residual(d0, d1, k, np.linalg.inv(w2c)) > 0.5


def _rotation(axis, angle) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


@pytest.mark.parametrize("angle", [0.4, 3.0])  # 3.0: the quaternion's w is near zero
def test_a_moved_set_renders_at_the_moved_camera_what_it_rendered_before(angle):
    rng = np.random.default_rng(3)
    cam = Camera(24, 16, 20.0, 20.0, 12.0, 8.0)
    image = rng.uniform(0.1, 0.9, (16, 24, 3))
    depth = rng.uniform(1.5, 2.5, (16, 24))
    gs = rgbd_gaussians(image, depth, cam, rng, pad=2)
    # Strong view-dependent colour, so a band-1 rotation error shows in the render.
    gs = dataclasses.replace(gs, sh_rest=rng.normal(0, 0.5, gs.sh_rest.shape).astype(np.float32))
    motion = np.eye(4)
    motion[:3, :3], motion[:3, 3] = _rotation([1, -2, 0.5], angle), [0.3, -1.0, 2.0]
    view = np.eye(4)  # a camera off the set's origin, so directions differ from pixel to pixel
    view[:3, :3], view[:3, 3] = _rotation([0, 1, 0], 0.15), [0.1, 0.05, 0.2]
    before = render_image(gs, dataclasses.replace(cam, world_to_camera=view))
    moved = move_gaussians(gs, motion)
    after = render_image(
        moved, dataclasses.replace(cam, world_to_camera=view @ np.linalg.inv(motion))
    )
    assert before.std() > 0.05  # the camera sees the set
    assert np.abs(after - before).max() < 2e-3
    assert np.allclose(
        np.linalg.norm(moved.quats, axis=1), np.linalg.norm(gs.quats, axis=1), rtol=1e-5
    )
    assert np.array_equal(moved.sh_dc, gs.sh_dc) and np.array_equal(moved.log_scales, gs.log_scales)


def test_move_gaussians_refuses_bands_it_cannot_turn():
    gs = rgbd_gaussians(
        np.full((8, 12, 3), 0.5), np.full((8, 12), 2.0), CAM, np.random.default_rng(0)
    )
    gs = dataclasses.replace(gs, sh_rest=np.zeros((len(gs), 8, 3), np.float32))
    with pytest.raises(ValueError, match="SH degree 0 or 1, not 2"):
        move_gaussians(gs, np.eye(4))
