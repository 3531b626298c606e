"""COLMAP's text model: ``cameras.txt`` (intrinsics) and ``images.txt`` (poses).

Conventions, checked against COLMAP's format documentation and the reference 3DGS trainer's
reader (``scene/colmap_loader.py``, ``scene/dataset_readers.py``):

- ``cameras.txt``: one line per camera, ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...``; ``#``
  starts a comment. Models read here, with their parameters:

  ===============  ==========================================================
  SIMPLE_PINHOLE   f, cx, cy
  PINHOLE          fx, fy, cx, cy
  SIMPLE_RADIAL    f, cx, cy, k                      (distortion ignored)
  RADIAL           f, cx, cy, k1, k2                 (distortion ignored)
  OPENCV           fx, fy, cx, cy, k1, k2, p1, p2    (distortion ignored)
  FULL_OPENCV      fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6  (ignored)
  ===============  ==========================================================

  Fisheye and the other models are refused: a pinhole is too far from them. Where a model's
  distortion is not zero the view is read as the pinhole with the same focal length and
  principal point, and a note says so: the fit's targets are renders of the dense set, which
  match a pinhole exactly; only the photos (``--images``) are then slightly off at the edges.
- COLMAP puts the centre of the top-left pixel at ``(0.5, 0.5)``, as phgs does, so ``cx``,
  ``cy`` are taken as they are.
- ``images.txt``: two lines per image. The first is ``IMAGE_ID QW QX QY QZ TX TY TZ
  CAMERA_ID NAME``: the Hamilton quaternion ``(qw, qx, qy, qz)`` and ``t`` are the
  world-to-camera transform (a world point ``X`` is at ``R(q) X + t`` in the camera), so
  the camera centre is ``-R(q)^T t``. The second lists the 2D points (``X Y POINT3D_ID``
  triples) and may be empty; it is skipped.
- Camera axes are OpenCV's (x right, y down, z forward).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError
from phgs_cli.gaussians import quat_to_rotmat
from phgs_cli.io.camera import Camera
from phgs_cli.views.base import SourceView, Views

# name: (parameter count, index of fx, of fy (None: fx), of cx, of cy)
MODELS = {
    "SIMPLE_PINHOLE": (3, 0, None, 1, 2),
    "PINHOLE": (4, 0, 1, 2, 3),
    "SIMPLE_RADIAL": (4, 0, None, 1, 2),
    "RADIAL": (5, 0, None, 1, 2),
    "OPENCV": (8, 0, 1, 2, 3),
    "FULL_OPENCV": (12, 0, 1, 2, 3),
}
_WIDE = (
    "OPENCV_FISHEYE", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "THIN_PRISM_FISHEYE",
    "RAD_TAN_THIN_PRISM_FISHEYE",
)  # fmt: skip
# A text model is about 100 bytes per image plus its 2D points; a file past this is not one
# that a capture produced, and reading it whole would only exhaust memory.
MAX_FILE_BYTES = 2 * 1024**3


def find_colmap_text(path: str | Path) -> tuple[Path, Path] | None:
    """``(cameras.txt, images.txt)`` for a folder holding them (or ``sparse/0`` holding them),
    or for either file; None when ``path`` is neither.

    Raises:
        CameraError: the folder holds only COLMAP's binary model, which is not read.
    """
    path = Path(path)
    if path.is_file() and path.name in ("cameras.txt", "images.txt"):
        folder = path.parent
    elif path.is_dir():
        folder = path
        if not (folder / "cameras.txt").exists() and (folder / "sparse" / "0").is_dir():
            folder = folder / "sparse" / "0"
    else:
        return None
    cams, imgs = folder / "cameras.txt", folder / "images.txt"
    if cams.is_file() and imgs.is_file():
        return cams, imgs
    if (folder / "cameras.bin").exists() or (folder / "images.bin").exists():
        raise CameraError(
            "COLMAP's binary model (cameras.bin, images.bin) is not read; convert it to text "
            "with: colmap model_converter --input_path DIR --output_path DIR --output_type TXT",
            folder,
        )
    if path.is_file() or cams.is_file() or imgs.is_file():
        lacking = imgs if cams.is_file() else cams
        raise CameraError(f"a COLMAP text model needs {lacking.name} beside it", folder)
    return None


def load_colmap_text(path: str | Path) -> Views:
    """Read a COLMAP text model.

    Args:
        path: the model's folder (or its ``sparse/0`` parent), or its ``cameras.txt`` or
            ``images.txt``.

    Returns:
        One view per image of ``images.txt``, in file order, without photos; ``name`` is the
        image's ``NAME``. A note lists the cameras whose distortion was ignored.

    Raises:
        CameraError: files missing or malformed (the message names the file and line),
            an unsupported camera model, or an image whose camera is not in ``cameras.txt``.
    """
    found = find_colmap_text(path)
    if found is None:
        raise CameraError("no COLMAP text model (cameras.txt + images.txt) here", path)
    cams_path, imgs_path = found
    cameras, distorted = _read_cameras(cams_path)
    views: list[SourceView] = []
    view_cameras: list[int] = []
    for lineno, fields in _image_lines(imgs_path):
        image_id, q, t, camera_id, name = _image_fields(fields, lineno, imgs_path)
        if camera_id not in cameras:
            raise CameraError(
                f"line {lineno}: image {image_id} uses camera {camera_id}, "
                f"which {cams_path.name} does not list",
                imgs_path,
            )
        w2c = np.eye(4)
        w2c[:3, :3] = quat_to_rotmat(q[None])[0]
        w2c[:3, 3] = t
        cam = cameras[camera_id]
        cam = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, w2c)
        view_cameras.append(camera_id)
        views.append(SourceView(cam, None, f"{imgs_path.name} image {image_id} '{name}'", name))
    if not views:
        raise CameraError("images.txt lists no images", imgs_path)
    notes = ()
    used = [c for c in view_cameras if c in distorted]
    if used:
        models = sorted({distorted[c] for c in used})
        n = len(used)
        notes = (
            f"{n} of {len(views)} views have lens distortion ({', '.join(models)}), read as "
            "pinhole cameras: undistort the photos (colmap image_undistorter) to match them "
            "exactly",
        )
    return Views(views, "colmap", notes)


def _lines(path: Path):
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise CameraError(f"cannot read: {exc.strerror}", path) from None
    if size > MAX_FILE_BYTES:
        raise CameraError(f"{size / 2**30:.1f} GiB is not a COLMAP text file", path)
    try:
        with open(path, encoding="utf-8") as fh:
            yield from enumerate(fh, start=1)
    except UnicodeDecodeError:
        raise CameraError("not a text file (not UTF-8)", path) from None
    except OSError as exc:
        raise CameraError(f"cannot read: {exc.strerror}", path) from None


def _floats(tokens: list[str], lineno: int, path: Path, what: str) -> list[float]:
    try:
        vals = [float(s) for s in tokens]
    except ValueError:
        raise CameraError(f"line {lineno}: {what} must be numbers", path) from None
    if not all(math.isfinite(v) for v in vals):
        raise CameraError(f"line {lineno}: {what} must be finite", path)
    return vals


def _expect(fields: list[str], layout: str, lineno: int, path: Path) -> None:
    """Refuse a line with fewer fields than ``layout`` names (``X...``: any number of X)."""
    need = sum(1 for name in layout.split() if not name.endswith("..."))
    if len(fields) < need:
        raise CameraError(f"line {lineno}: expected {layout}, got {len(fields)} fields", path)


def _int(token: str, lineno: int, path: Path, what: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise CameraError(
            f"line {lineno}: {what} must be an integer, got {token!r}", path
        ) from None


def _read_cameras(path: Path) -> tuple[dict[int, Camera], dict[int, str]]:
    cameras: dict[int, Camera] = {}
    distorted: dict[int, str] = {}
    for lineno, line in _lines(path):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        _expect(fields, "CAMERA_ID MODEL WIDTH HEIGHT PARAMS...", lineno, path)
        cid = _int(fields[0], lineno, path, "CAMERA_ID")
        model = fields[1].upper()
        if model not in MODELS:
            kind = "a fisheye or wide-angle model" if model in _WIDE else "not a model read here"
            raise CameraError(
                f"line {lineno}: camera model {fields[1][:40]} is {kind} (read: "
                f"{', '.join(MODELS)}); undistort the model first (colmap image_undistorter "
                "writes PINHOLE cameras)",
                path,
            )
        count, ifx, ify, icx, icy = MODELS[model]
        w = _int(fields[2], lineno, path, "WIDTH")
        h = _int(fields[3], lineno, path, "HEIGHT")
        if w <= 0 or h <= 0:
            raise CameraError(f"line {lineno}: WIDTH and HEIGHT must be positive", path)
        params = _floats(fields[4:], lineno, path, "PARAMS")
        if len(params) != count:
            raise CameraError(
                f"line {lineno}: {model} takes {count} parameters, got {len(params)}", path
            )
        fx = params[ifx]
        fy = params[ify] if ify is not None else fx
        if fx <= 0 or fy <= 0:
            raise CameraError(f"line {lineno}: focal lengths must be positive", path)
        if cid in cameras:
            raise CameraError(f"line {lineno}: CAMERA_ID {cid} is listed twice", path)
        cameras[cid] = Camera(w, h, fx, fy, params[icx], params[icy])
        if any(p != 0.0 for i, p in enumerate(params) if i not in (ifx, ify, icx, icy)):
            distorted[cid] = model
    if not cameras:
        raise CameraError("cameras.txt lists no cameras", path)
    return cameras, distorted


def _looks_like_image_line(fields: list[str]) -> bool:
    if len(fields) < 10 or len(fields) % 3 == 0:
        return False
    try:
        int(fields[0]), [float(s) for s in fields[1:8]], int(fields[8])
    except ValueError:
        return False
    return True


def _image_lines(path: Path):
    """``(line number, fields)`` of each image line, skipping the 2D-point line after each."""
    expect_points = False
    for lineno, line in _lines(path):
        fields = line.split()
        if expect_points:
            expect_points = False
            # The points line may be empty; a hand-written file may leave it out altogether,
            # which only an image line where a points line belongs can tell.
            if not _looks_like_image_line(fields):
                continue
        if not fields or fields[0].startswith("#"):
            continue
        yield lineno, fields
        expect_points = True


def _image_fields(fields: list[str], lineno: int, path: Path):
    _expect(fields, "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", lineno, path)
    image_id = _int(fields[0], lineno, path, "IMAGE_ID")
    vals = _floats(fields[1:8], lineno, path, "QW QX QY QZ TX TY TZ")
    q, t = np.array(vals[:4]), np.array(vals[4:])
    norm = float(np.linalg.norm(q))
    if not 1e-6 < norm < 1e6:
        raise CameraError(f"line {lineno}: quaternion QW QX QY QZ has norm {norm:.3g}", path)
    camera_id = _int(fields[8], lineno, path, "CAMERA_ID")
    # COLMAP writes the name as it is; one holding spaces spreads over the remaining fields.
    name = " ".join(fields[9:])
    return image_id, q / norm, t, camera_id, name
