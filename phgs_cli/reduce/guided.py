"""Reduction by merging, guided by the source image: the default reduction, as one call."""

from __future__ import annotations

import numpy as np

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.reduce.pixels import pixel_values
from phgs_cli.reduce.scores import ScoreContext, laplacian_edges


def merge_for_view(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    m: int,
    ctx: ScoreContext | None = None,
    options=None,
    other_views=(),
):
    """Merge ``gs`` to exactly ``m`` Gaussians, harder where the source image is flat.

    Args:
        gs: the dense set.
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        m: how many to keep.
        ctx: a :class:`ScoreContext` of ``gs`` at this view to reuse (built when None).
        options: the merge's :class:`phgs_cli.reduce.merge_options.MergeOptions` (None: defaults).
        other_views: more ``(image, camera)`` source views: a Gaussian's edge response is the
            strongest any view that shows it gives (:func:`view_edges`).

    Returns:
        The :class:`phgs_cli.reduce.merge.MergeResult`.
    """
    from phgs_cli.reduce.merge import merge_reduce

    ctx = ScoreContext(gs, camera, image) if ctx is None else ctx
    edges = view_edges(gs, ctx, image, other_views)
    return merge_reduce(gs, m, edges, options, depth=ctx.pixels.depth)


def view_edges(gs: GaussianSet, ctx: ScoreContext, image: np.ndarray, other_views=()) -> np.ndarray:
    """[N] each Gaussian's edge response at its pixel in ``image`` (``ctx``'s view), and with
    ``other_views`` (``(image, camera)`` pairs) the largest over the views it lies inside."""
    edges = ctx.gather(laplacian_edges(image))
    for img, cam in other_views:
        np.maximum(edges, pixel_values(gs.means, cam, laplacian_edges(img)), out=edges)
    return edges
