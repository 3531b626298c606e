"""Reduction by pruning: the paper's importance-mask sampling, as one call."""

from __future__ import annotations

import numpy as np

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.reduce.sampling import keep_count
from phgs_cli.reduce.scores import ScoreContext, select


def prune(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    keep: float,
    *,
    score: str = "im",
    seed: int = 0,
    ctx: ScoreContext | None = None,
) -> GaussianSet:
    """Keep ``floor(keep * N)`` Gaussians of ``gs`` drawn by criterion ``score``.

    Args:
        gs: the dense set.
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        keep: the keep ratio in (0, 1].
        score: a criterion of :func:`phgs_cli.reduce.scores.score_names` (``im``: the paper's
            ``2 E + opacity`` importance mask).
        seed: sampling seed.
        ctx: a :class:`ScoreContext` of ``gs`` at this view to reuse (built when None).

    Returns:
        The kept Gaussians in input order.

    Raises:
        UsageError: an unknown criterion or a ratio outside (0, 1].
    """
    m = keep_count(len(gs), keep=keep)
    ctx = ScoreContext(gs, camera, image) if ctx is None else ctx
    return gs.subset(select(score, ctx, m, seed))
