"""The fit's targets at the source views: each view's photo, or the dense file's render there.

:func:`prepare_targets` turns resolved :class:`~phgs_cli.views.base.Views` into what the
pipeline works with: for each view its target at the fit's working size (the long side
``RefinerOptions.size``) and the camera at that size, and for the first view the image that
guides the merge (the photo at its full size, or the render).

A view without photo is rendered from the dense set with the anti-aliasing the fit's own
dense targets use (:func:`phgs_cli.fit.dense_target`: 2 x 2 samples per pixel for
renders without dilation), so the same render is the view's target and, for the first view,
the merge's edge guidance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.errors import CameraError, UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.views.base import Views

__all__ = ["PreparedViews", "prepare_targets", "working_camera"]


@dataclass
class PreparedViews:
    """The source views ready for the merge and the fit.

    Attributes:
        image: [H, W, 3] the first view's merge guidance: its photo at full size, or the
            dense render at the working size.
        camera: the first view's camera at ``image``'s size.
        targets: each view's :class:`~phgs_cli.fit.FitView` at the working size.
        origins: each view's origin phrase (for the report).
        kinds: each view's target, ``"image"`` or ``"dense render"``.
        seconds: time spent rendering dense targets.
    """

    image: np.ndarray
    camera: Camera
    targets: list
    origins: list[str]
    kinds: list[str]
    seconds: float = 0.0


def working_camera(camera: Camera, size: int | None) -> Camera:
    """``camera`` scaled down so its long side is at most ``size`` (None or 0: as it is), the
    aspect kept to the nearest pixel as :func:`phgs_cli.io.image.fit_long_side` keeps it."""
    w, h = camera.width, camera.height
    if not size or max(w, h) <= size:
        return camera
    s = size / max(w, h)
    return camera.scaled_to(max(1, round(w * s)), max(1, round(h * s)))


def prepare_targets(
    views: Views,
    dense: GaussianSet,
    size: int | None,
    eps2d: float,
    supersample: int | None,
    max_megapixels: float,
    camera_paths: dict[int, str] | None = None,
) -> PreparedViews:
    """Load each view's photo (or render the dense set there) at the working ``size``.

    Args:
        views: the resolved source views (at least one).
        dense: the dense set, rendered where a view has no photo.
        size: the fit's working long side (``RefinerOptions.size``).
        eps2d: the rasterizer's dilation.
        supersample: the fit's ``FitOptions.supersample`` (None: 2 for eps2d 0, else 1).
        max_megapixels: the photo size limit.
        camera_paths: the camera file of view i where one was given, named in an aspect error.

    Raises:
        UsageError: a photo whose aspect ratio differs from its camera's.
        ImageError: a photo that cannot be read.
    """
    import time

    from phgs_cli.fit import FitView, dense_targets, target_samples
    from phgs_cli.io.image import WORK_MAX_SIDE, fit_long_side, load_image

    samples = target_samples(supersample, eps2d)
    guide = guide_cam = None
    targets, kinds = [], []
    # The views without photo rendered together: the dense set's arrays gathered once.
    unlit = {i: working_camera(v.camera, size) for i, v in enumerate(views) if v.image is None}
    t = time.perf_counter()
    renders = dict(zip(unlit, dense_targets(dense, list(unlit.values()), eps2d, samples),
                       strict=True))  # fmt: skip
    seconds = time.perf_counter() - t if unlit else 0.0
    for i, v in enumerate(views):
        if v.image is not None:
            # Beyond the working size nothing uses the pixels: reduced while decoded, unless
            # the fit is asked to work at full size.
            work = None if not size else max(WORK_MAX_SIDE, size)
            photo = load_image(v.image, max_megapixels, max_side=work)
            h, w = photo.shape[:2]
            where = (camera_paths or {}).get(i) or str(v.image)
            try:
                cam = v.camera.scaled_to(w, h, where)
            except CameraError as exc:  # two inputs that do not fit together
                raise UsageError(exc.message, exc.path) from None
            small = fit_long_side(photo, size)
            if i == 0:
                guide, guide_cam = photo, cam
            del photo
            target = np.ascontiguousarray(small, dtype=np.float32)
            targets.append(FitView(target, cam.scaled_to(small.shape[1], small.shape[0])))
            kinds.append("image")
        else:
            cam, target = unlit[i], renders.pop(i)
            if i == 0:
                guide, guide_cam = target, cam
            targets.append(FitView(target, cam, dense_render=samples == 1))
            kinds.append("dense render")
    return PreparedViews(guide, guide_cam, targets, [v.origin for v in views], kinds, seconds)
