"""Pinhole cameras in OpenCV axes (x right, y down, z forward), as JSON or embedded in a .ply.

Pixel ``(row i, column j)`` covers ``[j, j+1) x [i, i+1)`` in image coordinates, so its centre
is at ``(j + 0.5, i + 0.5)``: a point projecting to ``u = fx * x / z + cx`` lies in column
``floor(u)``. This is gsplat's convention and the rasterizer's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError

_KEYS = ("width", "height", "fx", "fy", "cx", "cy")


@dataclass(frozen=True)
class Camera:
    """Intrinsics at ``width x height`` plus a 4x4 world-to-camera matrix."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_to_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def K(self) -> np.ndarray:
        """[3, 3] intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in _KEYS}
        d["world_to_camera"] = np.asarray(self.world_to_camera).tolist()
        return d

    def scaled_to(self, width: int, height: int, path: str | None = None) -> Camera:
        """The same camera for an image of ``width x height`` (intrinsics scaled).

        Raises:
            CameraError: the aspect ratios differ by more than one pixel's rounding.
        """
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        # Allow the rounding of a resize to whole pixels, nothing more.
        if abs(sx - sy) > 1.0 / min(self.width, self.height) + 1e-9:
            raise CameraError(
                f"image is {width}x{height} but the camera is {self.width}x{self.height}: "
                f"aspect ratios differ ({width / height:.4f} vs {self.width / self.height:.4f})",
                path,
            )
        return Camera(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
            self.world_to_camera,
        )

    def to_camera_frame(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] world points to [N, 3] camera-frame points."""
        w2c = np.asarray(self.world_to_camera, dtype=np.float64)
        if np.array_equal(w2c, np.eye(4)):
            return points.astype(np.float64, copy=False)
        return points.astype(np.float64) @ w2c[:3, :3].T + w2c[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project [N, 3] world points.

        Returns:
            ``u`` [N], ``v`` [N] image coordinates and camera depth ``z`` [N]. Points at
            ``z <= 0`` get NaN coordinates.
        """
        w2c = np.asarray(self.world_to_camera, dtype=np.float64)
        if np.array_equal(w2c, np.eye(4)):
            # Column by column: the returned depth must not keep an [N, 3] float64 copy alive.
            x, y, z = (points[:, i].astype(np.float64) for i in range(3))
        else:
            p = self.to_camera_frame(points)
            x, y, z = p[:, 0], p[:, 1], p[:, 2].copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0, 1.0 / z, np.nan)
        return self.fx * x * inv + self.cx, self.fy * y * inv + self.cy, z


def camera_from_dict(d: dict, path: str | None = None) -> Camera:
    if not isinstance(d, dict):
        raise CameraError("camera JSON must be an object with width, height, fx, fy, cx, cy", path)
    missing = [k for k in _KEYS if k not in d]
    if missing:
        raise CameraError(f"camera is missing {', '.join(missing)}", path)
    try:
        vals = {k: float(d[k]) for k in _KEYS}
    except (TypeError, ValueError):
        raise CameraError("camera values must be numbers", path) from None
    except OverflowError:
        raise CameraError("camera values must be finite", path) from None
    if not all(math.isfinite(v) for v in vals.values()):
        raise CameraError("camera values must be finite", path)
    w, h = vals["width"], vals["height"]
    if w != int(w) or h != int(h) or w <= 0 or h <= 0:
        raise CameraError("width and height must be positive integers", path)
    if vals["fx"] <= 0 or vals["fy"] <= 0:
        raise CameraError("fx and fy must be positive", path)
    w2c = np.eye(4)
    if d.get("world_to_camera") is not None:
        try:
            w2c = np.asarray(d["world_to_camera"], dtype=np.float64)
        except (TypeError, ValueError, OverflowError, RecursionError):
            raise CameraError("world_to_camera must be a 4x4 matrix of numbers", path) from None
        if w2c.shape != (4, 4) or not np.isfinite(w2c).all():
            raise CameraError("world_to_camera must be a 4x4 matrix of finite numbers", path)
    return Camera(int(w), int(h), vals["fx"], vals["fy"], vals["cx"], vals["cy"], w2c)


def load_camera(path: str | Path) -> Camera:
    """Read a camera JSON file.

    The file holds ``{"width", "height", "fx", "fy", "cx", "cy"}`` and optionally
    ``"world_to_camera"`` (4x4, OpenCV axes; identity when absent).
    """
    path = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise CameraError("no such camera file", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CameraError(f"cannot read camera file: {exc}", path) from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CameraError(
            f"camera file is not valid JSON ({exc.msg}, line {exc.lineno})", path
        ) from None
    except RecursionError:
        raise CameraError("camera file is not valid JSON (nested too deeply)", path) from None
    except ValueError:  # an integer beyond Python's 4300-digit limit
        why = "a number with too many digits"
        raise CameraError(f"camera file is not valid JSON ({why})", path) from None
    return camera_from_dict(d, path)


def save_camera(camera: Camera, path: str | Path) -> None:
    Path(path).write_text(json.dumps(camera.to_dict(), indent=2) + "\n")


def _element_values(header, name: str) -> np.ndarray | None:
    el = header.element(name)
    if el is None or el.has_lists or len(el.properties) != 1:
        return None
    col = el.data[el.properties[0].name]
    return np.asarray(col, dtype=np.float64)


def camera_from_ply(header, path: str | None = None) -> Camera | None:
    """The camera a SHARP .ply embeds (``intrinsic``, ``image_size``, ``extrinsic``), or None.

    ``intrinsic`` is at the original image size: 9 values (a row-major 3x3 matrix) in current
    files, 4 values ``fx, fy, cx, cy`` in older ones. ``extrinsic`` is a row-major 4x4
    world-to-camera matrix (12 values, 3x4, in older files).
    """
    intr = _element_values(header, "intrinsic")
    size = _element_values(header, "image_size")
    if intr is None:
        return None
    if intr.size == 9:
        fx, cx, fy, cy = intr[0], intr[2], intr[4], intr[5]
    elif intr.size == 4:
        fx, fy, cx, cy = intr
    else:
        raise CameraError(f"embedded 'intrinsic' has {intr.size} values, expected 9 or 4", path)
    if size is not None and size.size == 2:
        w, h = int(size[0]), int(size[1])
    else:
        w, h = int(round(2 * cx)), int(round(2 * cy))
    w2c = np.eye(4)
    ext = _element_values(header, "extrinsic")
    if ext is not None:
        if ext.size == 16:
            w2c = ext.reshape(4, 4)
        elif ext.size == 12:
            w2c[:3] = ext.reshape(3, 4)
        else:
            raise CameraError(
                f"embedded 'extrinsic' has {ext.size} values, expected 16 or 12", path
            )
    return camera_from_dict(
        {
            "width": w,
            "height": h,
            "fx": fx,
            "fy": fy,
            "cx": cx,
            "cy": cy,
            "world_to_camera": w2c.tolist(),
        },
        path,
    )
