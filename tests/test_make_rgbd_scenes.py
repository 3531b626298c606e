"""make_rgbd_scenes.py --views: several frames' grids in one scene frame, on a made-up clip."""

from __future__ import annotations

import importlib.util
import json
from types import SimpleNamespace

import cv2
import numpy as np
from helpers import ROOT

from phgs_cli.io.camera import load_camera
from phgs_cli.io.ply import read_gaussians
from phgs_cli.raster import default_eps2d, render_image
from phgs_cli.views import load_views_file

_spec = importlib.util.spec_from_file_location(
    "make_rgbd_scenes", ROOT / "benchmarks" / "make_rgbd_scenes.py"
)
make = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make)


def _clip(root, n=3):
    """A 7-Scenes-layout clip at the benchmark's size: a textured wall 2 m away, the camera
    moving 0.1 m right and turning a little from frame to frame."""
    frames = root / "frames"
    frames.mkdir(parents=True)
    np.savetxt(root / "camera-intrinsics.txt", [[300, 0, 192], [0, 300, 128], [0, 0, 1]])
    rng = np.random.default_rng(0)
    for i in range(n):
        stem = frames / f"frame-{i:06d}"
        colour = cv2.resize(rng.integers(0, 256, (16, 24, 3), np.uint8), (384, 256))
        cv2.imwrite(f"{stem}.color.jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 100])
        cv2.imwrite(f"{stem}.depth.png", np.full((256, 384), 2000, np.uint16))
        a = 0.05 * i
        c2w = np.eye(4)
        c2w[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        c2w[0, 3] = 0.1 * i
        np.savetxt(f"{stem}.pose.txt", c2w)
    return root


def test_a_two_view_scene_holds_both_grids_in_the_first_camera_frame(tmp_path):
    clip = _clip(tmp_path / "clip")
    out = tmp_path / "scenes"
    make.main([str(clip), "--out", str(out), "--views", "2", "--fit-steps", "0", "--frames", "0"])
    (name,) = json.loads((out / "manifest.json").read_text())["scenes"]
    d = out / name
    assert name == "clip_000000-000002_v2"
    views = load_views_file(d / "views.json").views
    assert [v.image.name for v in views] == ["source.png", "01.png"]
    # The target is the frame between the sources (no frame before the first).
    assert json.loads((d / "meta.json").read_text())["targets"] == ["frames/frame-000001"]
    dense = read_gaussians(d / "dense.ply")
    half = len(dense) // 2
    eps2d = default_eps2d(dense)
    # Frame 2's grid, made in its own camera's frame, renders the same at its identity camera
    # as its moved copy in the scene renders at the scene's camera for frame 2.
    img, depth, _ = make.load_7scenes_frame(clip / "frames" / "frame-000002")
    cam = load_camera(d / "camera.json")
    args = SimpleNamespace(seed=0, layout="flash3d", fit_steps=0)
    own, _ = make.frame_gaussians(make.quantise(img), depth, cam, 2, args)
    at_home = render_image(own, cam, eps2d)
    moved = render_image(dense.subset(np.arange(half, len(dense))), views[1].camera, eps2d)
    assert np.abs(moved - at_home).max() < 5e-3
    first = render_image(dense.subset(np.arange(half)), views[0].camera, eps2d)
    assert np.abs(first - at_home).mean() > 0.02  # the two grids differ: the check has teeth
    assert np.allclose(
        load_camera(d / "targets" / "00.json").world_to_camera[0, 3], -0.1 * np.cos(0.05), atol=1e-3
    )
