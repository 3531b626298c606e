"""The ``cameras.json`` the reference 3DGS trainer (graphdeco-inria) writes beside its .ply.

The file is a JSON list, one entry per training (and test) camera::

    {"id": 0, "img_name": "00001", "width": 1959, "height": 1090,
     "position": [x, y, z], "rotation": [[...], [...], [...]], "fx": 1159.6, "fy": 1164.7}

Conventions, checked against the trainer's own code (``utils/camera_utils.py``,
``camera_to_JSON``, and ``scene/dataset_readers.py``):

- The trainer keeps a camera as ``R`` (the transpose of COLMAP's world-to-camera rotation, that
  is the camera-to-world rotation) and ``T`` (COLMAP's world-to-camera translation). It builds
  the world-to-camera matrix ``[R^T | T]``, inverts it, and writes the inverse's translation as
  ``position`` and its rotation as ``rotation``. So ``position`` is the camera centre in world
  coordinates and ``rotation`` is camera-to-world: its columns are the camera's x, y, z axes
  in world coordinates, rows written one list each.
- The camera axes are COLMAP's, which are OpenCV's (x right, y down, z forward); scenes from
  Blender-style ``transforms.json`` are converted to those axes by the trainer before writing.
- ``fx``, ``fy`` come from the field of view at ``width x height``, the size the trainer ran
  at (after its ``--resolution`` downscale), not necessarily the photos' size: a photo of
  another size with the same aspect ratio is matched by scaling the intrinsics.
- The trainer renders with the principal point at the image centre and writes no ``cx``,
  ``cy``; here ``cx = width / 2``, ``cy = height / 2``.
- ``img_name`` is the photo's file name without its extension (the trainer cuts it at the
  first dot for COLMAP scenes, at the last for Blender ones).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError
from phgs_cli.io.camera import Camera
from phgs_cli.views.base import SourceView, Views, nearest_rotation, world_to_camera_from_pose

# A trainer's cameras.json is about 500 bytes per camera; this bounds what a damaged or hostile
# file can make the reader hold, far above any capture.
MAX_FILE_BYTES = 256 * 1024 * 1024

_REQUIRED = ("width", "height", "position", "rotation", "fx", "fy")


def load_inria_cameras(path: str | Path) -> Views:
    """Read an INRIA ``cameras.json``.

    Args:
        path: the file.

    Returns:
        One view per entry, in file order, without images; ``name`` is the entry's
        ``img_name`` (or its ``id`` when it has none).

    Raises:
        CameraError: the file is missing, unreadable, not JSON, not a list of camera entries,
            or an entry lacks a field or holds a bad value (the message names the entry's
            index and the field).
    """
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, list):
        raise CameraError(
            "not an INRIA cameras.json: expected a JSON list of camera entries, "
            f"found a JSON {type(data).__name__}",
            path,
        )
    if not data:
        raise CameraError("cameras.json lists no cameras", path)
    views = [_entry_view(entry, i, path) for i, entry in enumerate(data)]
    return Views(views, "inria")


def _read_json(path: Path):
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise CameraError("no such cameras file", path) from None
    except OSError as exc:
        raise CameraError(f"cannot read: {exc.strerror}", path) from None
    if path.is_dir():
        raise CameraError("is a folder, not a cameras.json file", path)
    if size > MAX_FILE_BYTES:
        raise CameraError(
            f"cameras file is {size / 2**20:.0f} MiB; more than {MAX_FILE_BYTES >> 20} MiB "
            "is not a camera list",
            path,
        )
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CameraError(f"cannot read cameras file: {exc}", path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CameraError(f"not valid JSON ({exc.msg}, line {exc.lineno})", path) from None
    except RecursionError:
        raise CameraError("not valid JSON (nested too deeply)", path) from None
    except ValueError:  # an integer beyond Python's digit limit
        raise CameraError("not valid JSON (a number with too many digits)", path) from None


def _bad(path: Path, i: int, key: str, what: str) -> CameraError:
    return CameraError(f"entry {i}: '{key}' {what}", path)


def _number(entry: dict, key: str, i: int, path: Path) -> float:
    v = entry[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _bad(path, i, key, f"must be a number, got {json.dumps(v)[:40]}")
    try:
        f = float(v)
    except OverflowError:
        raise _bad(path, i, key, "must be finite") from None
    if not math.isfinite(f):
        raise _bad(path, i, key, "must be finite")
    return f


def _array(entry: dict, key: str, shape: tuple, i: int, path: Path) -> np.ndarray:
    what = "a list of 3 numbers" if shape == (3,) else "a 3x3 matrix (3 lists of 3 numbers)"
    try:
        a = np.asarray(entry[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise _bad(path, i, key, f"must be {what}") from None
    if a.shape != shape:
        raise _bad(path, i, key, f"must be {what}, got shape {list(a.shape)}")
    if not np.isfinite(a).all():
        raise _bad(path, i, key, f"must be {what} of finite numbers")
    return a


def _entry_view(entry, i: int, path: Path) -> SourceView:
    if not isinstance(entry, dict):
        raise CameraError(f"entry {i}: expected a JSON object, got {type(entry).__name__}", path)
    missing = [k for k in _REQUIRED if k not in entry]
    if missing:
        raise CameraError(f"entry {i}: missing {', '.join(repr(k) for k in missing)}", path)
    size = {}
    for key in ("width", "height"):
        v = _number(entry, key, i, path)
        if v != int(v) or v <= 0:
            raise _bad(path, i, key, f"must be a positive integer, got {entry[key]}")
        size[key] = int(v)
    focal = {}
    for key in ("fx", "fy"):
        focal[key] = _number(entry, key, i, path)
        if focal[key] <= 0:
            raise _bad(path, i, key, f"must be positive, got {entry[key]}")
    position = _array(entry, "position", (3,), i, path)
    rotation, why = nearest_rotation(_array(entry, "rotation", (3, 3), i, path))
    if rotation is None:
        raise _bad(path, i, "rotation", why)
    w, h = size["width"], size["height"]
    camera = Camera(
        w, h, focal["fx"], focal["fy"], w / 2.0, h / 2.0,
        world_to_camera_from_pose(rotation, position),
    )  # fmt: skip
    name = entry.get("img_name")
    if not isinstance(name, str) or not name:
        name = str(entry["id"]) if isinstance(entry.get("id"), (int, str)) else ""
    label = f" '{name}'" if name else ""
    return SourceView(camera, None, f"{path.name} #{i}{label}", name)
