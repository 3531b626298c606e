"""The source views of one scene: the camera of an image, and each view's target."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from phgs_cli import report as rep
from phgs_cli.errors import CameraError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera, camera_from_ply, load_camera


def resolve_camera(
    gs: GaussianSet, camera_path: str | Path | None, image: np.ndarray, ply_path: str
) -> tuple[Camera, str]:
    """The source camera at the image's size, and where it came from.

    Raises:
        CameraError: no camera, a bad one, or an aspect ratio that differs from the image's.
    """
    if camera_path is not None:
        cam, origin = load_camera(camera_path), str(camera_path)
        where = str(camera_path)
    else:
        cam = camera_from_ply(gs.header, ply_path) if gs.header is not None else None
        if cam is None:
            raise CameraError("the file embeds no camera: pass --camera CAM.json", ply_path)
        origin, where = "embedded", ply_path
    h, w = image.shape[:2]
    return cam.scaled_to(w, h, where), origin


def source_targets(views, gs, sources, options, stage):
    """The merge's guidance, the fit's targets and the report's words on the source views.

    Returns:
        ``(image, camera, targets, options, report)``: the first view's guidance image and its
        camera, every view's :class:`~phgs_cli.fit.FitView` (None where no view could
        be derived: ``options`` then merges without a fit), and the report's entries.
    """
    ref = options.refiner
    if len(views) == 0:
        # No camera to fit at: the merge alone, its edge guidance flat (a camera that sees
        # nothing is as good as any).
        why = "; ".join(views.notes).removeprefix("no view derived: ")
        options = replace(
            options,
            fit=replace(options.fit, iterations=0),
            refiner=replace(ref, steps=0, check=False),
        )
        camera = Camera(64, 64, 32.0, 32.0, 32.0, 32.0)
        image = np.zeros((64, 64, 3), np.float32)
        return image, camera, None, options, rep.no_view_entries(views, why)
    from phgs_cli.raster import default_eps2d
    from phgs_cli.views.targets import prepare_targets

    if any(v.image is None for v in views):
        stage("render views")
        from phgs_cli import warmup

        warmup.wait()  # a cold cache's render kernels, compiled in the background
    eps2d = default_eps2d(gs) if ref.eps2d is None else ref.eps2d
    given = {i: str(c) for i, c in enumerate(sources.cameras)} if sources.images else {}
    prepared = prepare_targets(
        views, gs, ref.size, eps2d, options.fit.supersample,
        options.limits.max_image_megapixels, given,
    )  # fmt: skip
    if len(views) == 1 and views.source == "args" and sources.images and not sources.cameras:
        origin = "embedded"  # a lone --image on a file that embeds its camera
    elif len(views) == 1 and views.source == "args" and sources.cameras:
        origin = str(sources.cameras[0])
    else:
        origin = views[0].origin
    report = rep.view_entries(views, origin, prepared)
    return prepared.image, prepared.camera, prepared.targets, options, report
