"""Several source views given by hand: repeated ``--image``/``--camera``, or a views file.

A views file (``--views views.json``) is a JSON list, or an object whose ``"views"`` is one, of
entries ``{"image": PATH, "camera": CAMERA}``:

- ``image``: the photo at that camera; optional (absent or null: the fit matches the dense
  set's render there);
- ``camera``: the path of a camera JSON (``phgs_cli.io.camera.load_camera``'s format) or the
  camera itself as an object of that format;
- relative paths are relative to the views file's folder.

A file the user named that is not there is a usage error (exit 2); a camera file that is
there but malformed is a camera error, as for ``--camera``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from phgs_cli.errors import CameraError, UsageError
from phgs_cli.io.camera import Camera, camera_from_dict, load_camera
from phgs_cli.views.base import SourceView, Views

_ENTRY_KEYS = ("image", "camera")
# A views file lists a handful of views; past this it is not one.
MAX_FILE_BYTES = 64 * 1024 * 1024


def pair_args(
    images: Sequence[str | Path], cameras: Sequence[str | Path]
) -> list[tuple[Path | None, Path | None]]:
    """Pair repeated ``--image`` and ``--camera`` values, in the order given.

    - As many cameras as images: the i-th image with the i-th camera.
    - One image and no camera: that image alone (its camera comes from the .ply or the
      default, as for a single source view).
    - Cameras and no image: one view per camera, without photo.

    Returns:
        ``(image, camera)`` pairs; either may be None as above.

    Raises:
        UsageError: any other combination (several images and no camera, or counts that
            differ), in one line saying what to give.
    """
    imgs = [Path(p) for p in images]
    cams = [Path(p) for p in cameras]
    if len(imgs) == len(cams):
        return list(zip(imgs, cams, strict=True))
    if not cams and len(imgs) == 1:
        return [(imgs[0], None)]
    if not imgs:
        return [(None, c) for c in cams]
    if not cams:
        raise UsageError(
            f"{len(imgs)} --image but no --camera: several source views need one --camera "
            "each, in the same order (or list them in a --views file)"
        )
    raise UsageError(
        f"{len(imgs)} --image but {len(cams)} --camera: give one --camera per --image, "
        "in the same order (or list the views in a --views file)"
    )


def views_from_args(
    images: Sequence[str | Path],
    cameras: Sequence[str | Path],
    default_camera: Callable[[Path], Camera] | None = None,
) -> Views:
    """The source views of repeated ``--image``/``--camera`` (:func:`pair_args`).

    Args:
        images: the ``--image`` values.
        cameras: the ``--camera`` values.
        default_camera: the camera of a lone image without ``--camera`` (the .ply's embedded
            one, a sidecar, or the default at the image's size); None: such an image is an
            error.

    Raises:
        UsageError: counts that do not pair, a named file that does not exist, or a lone
            image without camera and no ``default_camera``.
        CameraError: a camera file is malformed.
    """
    views = []
    pairs = pair_args(images, cameras)
    for i, (img, cam) in enumerate(pairs, start=1):
        if img is not None and not img.is_file():
            raise UsageError("--image: no such image file", img)
        tag = f"--image {img.name}" if img is not None else ""
        if cam is None:
            if default_camera is None:
                raise UsageError("--image without --camera: give the camera it was taken at", img)
            camera = default_camera(img)
            origin = tag
        else:
            if not cam.is_file():
                raise UsageError("--camera: no such camera file", cam)
            camera = load_camera(cam)
            origin = f"{tag} --camera {cam.name}".strip()
        if len(pairs) > 1:
            origin = f"view {i}: {origin}"
        views.append(SourceView(camera, img, origin))
    return Views(views, "args")


def load_views_file(path: str | Path) -> Views:
    """Read a views file (format above).

    Raises:
        UsageError: the file or a file it names is missing, it is not JSON, not a list of
            entries, or an entry lacks ``camera`` or has a key other than ``image``/``camera``
            (the message names the entry, counting from 0).
        CameraError: a camera, given inline or as a file, is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(
            "--views: no such file" if not path.exists() else "--views: not a file", path
        )
    if path.stat().st_size > MAX_FILE_BYTES:
        raise UsageError(f"--views: more than {MAX_FILE_BYTES >> 20} MiB is not a views file", path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"--views: cannot read: {exc}", path) from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"--views: not valid JSON ({exc.msg}, line {exc.lineno})", path) from None
    except (RecursionError, ValueError):
        raise UsageError("--views: not valid JSON", path) from None
    if isinstance(data, dict) and "views" in data:
        data = data["views"]
    if not isinstance(data, list):
        raise UsageError(
            '--views: expected a JSON list of {"image": ..., "camera": ...} entries', path
        )
    if not data:
        raise UsageError("--views: the file lists no views", path)
    folder = path.parent
    views = []
    for i, entry in enumerate(data):
        where = f"entry {i}"
        if not isinstance(entry, dict):
            raise UsageError(f"--views: {where}: expected an object with image and camera", path)
        unknown = [k for k in entry if k not in _ENTRY_KEYS]
        if unknown:
            raise UsageError(
                f"--views: {where}: unknown key {unknown[0]!r} (an entry has image, camera)", path
            )
        if entry.get("camera") is None:
            raise UsageError(f"--views: {where}: no camera", path)
        image = entry.get("image")
        img_path = None
        if image is not None:
            if not isinstance(image, str) or not image:
                raise UsageError(f"--views: {where}: image must be a file path", path)
            img_path = folder / image
            if not img_path.is_file():
                raise UsageError(f"--views: {where}: no such image file {image!r}", path)
        cam = entry["camera"]
        if isinstance(cam, dict):
            try:
                camera = camera_from_dict(cam, str(path))
            except CameraError as exc:
                raise CameraError(f"{where}: {exc.message}", path) from None
            cam_label = "inline camera"
        elif isinstance(cam, str) and cam:
            cam_path = folder / cam
            if not cam_path.is_file():
                raise UsageError(f"--views: {where}: no such camera file {cam!r}", path)
            camera = load_camera(cam_path)
            cam_label = cam_path.name
        else:
            raise UsageError(
                f"--views: {where}: camera must be a camera file path or a camera object", path
            )
        label = f"{img_path.name} @ {cam_label}" if img_path is not None else cam_label
        views.append(SourceView(camera, img_path, f"{path.name} #{i} {label}"))
    return Views(views, "views-file")
