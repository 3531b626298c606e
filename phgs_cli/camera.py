"""Deprecated path, kept for one release: use phgs_cli.io.camera."""

from phgs_cli.io.camera import (
    Camera,
    camera_from_dict,
    camera_from_ply,
    load_camera,
    save_camera,
)

__all__ = [
    "Camera",
    "camera_from_dict",
    "camera_from_ply",
    "load_camera",
    "save_camera",
]
