"""phgs_cli.io.camera: cameras from JSON and from SHARP's PLY elements."""

from __future__ import annotations

import numpy as np

from phgs_cli.io.camera import Camera, camera_from_ply, load_camera
from phgs_cli.io.ply.sharp import sharp_header


def test_embedded_camera_is_scaled_to_the_image():
    h = sharp_header(10, 640, 480, 500.0)
    cam = camera_from_ply(h)
    assert (cam.width, cam.height, cam.fx, cam.cx, cam.cy) == (640, 480, 500.0, 320.0, 240.0)
    small = cam.scaled_to(320, 240)
    assert (small.fx, small.fy, small.cx, small.cy) == (250.0, 250.0, 160.0, 120.0)
    legacy = camera_from_ply(sharp_header(10, 640, 480, 500.0, legacy=True))
    assert legacy.to_dict() == cam.to_dict()


def test_load_camera_round_trip(tmp_path):
    from phgs_cli.io.camera import save_camera

    w2c = np.eye(4)
    w2c[0, 3] = 0.5
    cam = Camera(10, 8, 9.0, 9.5, 5.0, 4.0, w2c)
    save_camera(cam, tmp_path / "c.json")
    back = load_camera(tmp_path / "c.json")
    assert back.to_dict() == cam.to_dict()
