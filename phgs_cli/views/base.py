"""What every reader of source views returns, and the pose arithmetic they share."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from phgs_cli.io.camera import Camera

# A rotation read from a file must be one to this tolerance (max |R^T R - I|): files round to
# 6-8 digits, and a matrix further off is a different quantity (a scaled or sheared matrix,
# or a pose in the wrong field), not a rotation with rounding.
ROTATION_TOLERANCE = 1e-3


@dataclass(frozen=True)
class SourceView:
    """One view the fit visits: a camera, the photo taken there if any, and where it came from.

    Attributes:
        camera: the camera (OpenCV axes, world-to-camera).
        image: the photo at this camera, or None (the fit then matches the dense set's render).
        origin: a short phrase for the report, e.g. ``"cameras.json #3 '00012'"``.
        name: the image name the camera file gives (INRIA ``img_name``, COLMAP ``NAME``), used
            to find the photo in an image folder; empty when the file names none.
    """

    camera: Camera
    image: Path | None = None
    origin: str = ""
    name: str = ""

    @property
    def centre(self) -> np.ndarray:
        """[3] the camera centre in world coordinates."""
        return camera_centre(self.camera)

    @property
    def direction(self) -> np.ndarray:
        """[3] the unit viewing direction (the camera's +z axis) in world coordinates."""
        return np.asarray(self.camera.world_to_camera, dtype=np.float64)[2, :3].copy()


@dataclass(frozen=True)
class Views:
    """A list of source views with the one-line notes the report prints about them.

    Attributes:
        views: the views, in the order the source gives them.
        source: what produced them: ``"inria"``, ``"colmap"``, ``"views-file"``, ``"args"``,
            or a derived rule (``"grid"``, ``"origin"``, ``"orbit"``, ``"inside"``, ``"none"``).
        notes: remarks for the report (distortion ignored, images missing, subset taken, why
            no view could be derived, ...).
    """

    views: list[SourceView]
    source: str
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __len__(self) -> int:
        return len(self.views)

    def __iter__(self):
        return iter(self.views)

    def __getitem__(self, i: int) -> SourceView:
        return self.views[i]

    def with_note(self, note: str) -> Views:
        return replace(self, notes=(*self.notes, note))

    @property
    def cameras(self) -> list[Camera]:
        return [v.camera for v in self.views]


def camera_centre(camera: Camera) -> np.ndarray:
    """[3] the centre of ``camera`` in world coordinates: ``-R^T t`` of its world-to-camera."""
    w2c = np.asarray(camera.world_to_camera, dtype=np.float64)
    return -w2c[:3, :3].T @ w2c[:3, 3]


def world_to_camera_from_pose(c2w_rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """[4, 4] world-to-camera from a camera-to-world rotation [3, 3] and a centre [3]."""
    r = np.asarray(c2w_rotation, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    w2c = np.eye(4)
    w2c[:3, :3] = r.T
    w2c[:3, 3] = -r.T @ c
    return w2c


def nearest_rotation(m: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The rotation nearest [3, 3] ``m`` (SVD), or None and why ``m`` is not one.

    Returns:
        ``(rotation, "")`` when ``m`` is a rotation to :data:`ROTATION_TOLERANCE`, else
        ``(None, reason)``.
    """
    m = np.asarray(m, dtype=np.float64)
    err = float(np.abs(m.T @ m - np.eye(3)).max())
    if err > ROTATION_TOLERANCE:
        return None, f"is not a rotation (columns not orthonormal: off by {err:.3g})"
    if np.linalg.det(m) < 0:
        return None, "is a reflection (determinant -1), not a rotation"
    u, _, vt = np.linalg.svd(m)
    return u @ vt, ""


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """[4, 4] world-to-camera of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The image's up (its -y axis) is as close to ``up`` as the view direction allows; when
    ``up`` is along the view direction another world axis takes its place.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6 * np.linalg.norm(up):
        # Looking straight along up: any image up perpendicular to the view will do, so take
        # the world axis least aligned with it, for a result that depends on nothing else.
        x = np.cross(z, np.eye(3)[int(np.argmin(np.abs(z)))])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return world_to_camera_from_pose(np.stack([x, y, z], axis=1), eye)
