"""Reduction by merging, guided by the source image: the default reduction, as one call."""

from __future__ import annotations

import numpy as np

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.reduce.scores import ScoreContext, laplacian_edges


def merge_for_view(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    m: int,
    ctx: ScoreContext | None = None,
    options=None,
):
    """Merge ``gs`` to exactly ``m`` Gaussians, harder where the source image is flat.

    Args:
        gs: the dense set.
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        m: how many to keep.
        ctx: a :class:`ScoreContext` of ``gs`` at this view to reuse (built when None).
        options: the merge's :class:`phgs_cli.reduce.merge.MergeOptions` (None: defaults).

    Returns:
        The :class:`phgs_cli.reduce.merge.MergeResult`.
    """
    from phgs_cli.reduce.merge import merge_reduce

    ctx = ScoreContext(gs, camera, image) if ctx is None else ctx
    edges = ctx.gather(laplacian_edges(image))
    return merge_reduce(gs, m, edges, options, depth=ctx.pixels.depth)
