"""The fit's views: the cameras beside the source, their dense targets, the schedule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from phgs_cli.fit.options import (
    NEARBY_DIRECTIONS,
    FitOptions,
    FitView,
    nearby_scale_for,
    nearby_views_for,
    target_samples,
)
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.profiling import span
from phgs_cli.raster import DEFAULT_EPS2D


def nearby_cameras(camera: Camera, depth: float, n: int, baseline: float) -> list[Camera]:
    """``n`` cameras moved ``baseline * depth`` beside ``camera``, looking the same way.

    Args:
        camera: the source camera.
        depth: the scene's typical depth in that camera (world units).
        n: how many (0..6): right, left, down, up, back, forward in that order.
        baseline: the move as a share of ``depth``.
    """
    out = []
    for d in NEARBY_DIRECTIONS[:n]:
        w2c = np.array(camera.world_to_camera, dtype=np.float64)
        # Moving the camera by +d (camera frame) moves every point by -d in its frame.
        w2c[:3, 3] -= baseline * depth * np.asarray(d, np.float64)
        out.append(replace(camera, world_to_camera=w2c))
    return out


def median_depth(gs: GaussianSet, camera: Camera) -> float:
    """The median depth of ``gs``'s centres in front of ``camera`` (1.0 when none are)."""
    z = camera.to_camera_frame(gs.means)[:, 2]
    z = z[z > 1e-6]
    return float(np.median(z)) if z.size else 1.0


def fit_views(
    dense: GaussianSet | None,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions,
    eps2d: float = DEFAULT_EPS2D,
) -> list[FitView]:
    """The fit's targets: the source image, then the dense set's renders beside it.

    Args:
        dense: the set the reduction started from (None: the source view only).
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        options: how many nearby views and how far.
        eps2d: rasterizer dilation.
    """
    return fit_views_and_source(dense, image, camera, options, eps2d, source=False)[0]


def fit_views_and_source(
    dense: GaussianSet | None,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions,
    eps2d: float = DEFAULT_EPS2D,
    source: bool = True,
) -> tuple[list[FitView], np.ndarray | None]:
    """:func:`fit_views`, and where it renders the dense set beside the source, the dense
    set's render at the source view too (``render_image``'s [H, W, 3] float64, the same
    values; None where no dense target is made, or ``source`` is False: the caller holds that
    render already): one gather of the dense set's arrays and one depth sort serve both, and
    the check compares the written set against that render."""
    views = [FitView(np.ascontiguousarray(image, dtype=np.float32), camera)]
    n = nearby_views_for(options, eps2d)
    if dense is None or n == 0 or options.iterations == 0:
        return views, None
    depth = median_depth(dense, camera)
    supersample = target_samples(options.supersample, eps2d)
    s = nearby_scale_for(options, eps2d)
    size = (max(1, round(camera.width * s)), max(1, round(camera.height * s)))
    cams = [c.scaled_to(*size) for c in nearby_cameras(camera, depth, n, options.baseline)]
    with span("fit.dense_targets"):
        renders = _dense_renders(dense, cams, eps2d, supersample, camera if source else None)
    targets = renders[1:] if source else renders
    views += [FitView(t, c) for t, c in zip(targets, cams, strict=True)]
    if not source:
        return views, None
    return views, np.clip(renders[0].astype(np.float64), 0.0, 1.0)


def dense_targets(
    dense: GaussianSet, cameras: list[Camera], eps2d: float, supersample: int = 1
) -> list[np.ndarray]:
    """The dense set's render at each camera, each pixel the mean of ``supersample`` x
    ``supersample`` samples, clipped to [0, 1]: [H, W, 3] float32 each.

    A photograph integrates light over each pixel; one sample per pixel aliases the many
    sub-pixel Gaussians of a dense set rendered without dilation (SHARP-layout files, eps2d 0),
    and a reduced set fitted to that aliasing inherits it at novel views.
    """
    return _dense_renders(dense, cameras, eps2d, supersample)


def _dense_renders(dense, cameras, eps2d, supersample, source=None) -> list[np.ndarray]:
    """:func:`dense_targets`, after the unclipped one-sample render at ``source`` where
    given (``render_colors``' image there)."""
    from phgs_cli.raster.numpy_api import render_colors

    s = supersample
    fine = [c if s == 1 else c.scaled_to(c.width * s, c.height * s) for c in cameras]
    first = [] if source is None else [source]
    renders = render_colors(dense, first + fine, eps2d)
    out = renders[: len(first)]
    for camera, img in zip(cameras, renders[len(first) :], strict=True):
        if s > 1:  # each sample clipped, then averaged in float64
            img = np.clip(img, 0.0, 1.0, dtype=np.float64)
            img = img.reshape(camera.height, s, camera.width, s, 3).mean(axis=(1, 3))
        out.append(np.clip(img, 0.0, 1.0).astype(np.float32, copy=False))
    return out


def dense_target(
    dense: GaussianSet, camera: Camera, eps2d: float, supersample: int = 1
) -> np.ndarray:
    """:func:`dense_targets` at one camera."""
    return dense_targets(dense, [camera], eps2d, supersample)[0]


def view_schedule(iterations: int, n_views: int) -> list[int]:
    """Which view each of the ``iterations + 1`` renders uses: in turn, the last one at the
    source view (index 0) so the final iterate is always judged."""
    return [it % n_views for it in range(iterations)] + [0]
