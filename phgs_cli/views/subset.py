"""A few cameras spread over a capture of hundreds: farthest-point sampling.

Each camera becomes a point in six dimensions: its centre, moved to the centres' mean and
divided by their RMS distance from it, and its unit viewing direction. The first pick is the
camera nearest the mean of those points (the most typical view); each next pick is the camera
farthest from every camera picked so far (largest distance to its nearest pick), ties going to
the earlier camera in the file. So the picks depend on nothing but the cameras and their order:

- an orbit (cameras on a sphere looking in) is covered all round, since opposite cameras differ
  by 2 in position and 2 in direction;
- a forward-facing capture (cameras on a small patch, looking one way) is spread over the patch:
  the normalisation makes its positions count whatever the scene's units;
- a panorama (cameras at one spot) is spread over the directions alone.

Cameras that coincide in centre and direction are never picked twice, so fewer than ``k`` come
back when the capture has fewer distinct views.
"""

from __future__ import annotations

import numpy as np

from phgs_cli.views.base import Views

# Enough views to see a capture from every side while costing the fit a few times the
# single-view default, not hundreds.
DEFAULT_MAX_VIEWS = 8


def spread_indices(centres: np.ndarray, directions: np.ndarray, k: int) -> list[int]:
    """Indices of at most ``k`` cameras spread out, in the order they were picked.

    The first ``j`` picks are also the ``j`` that the rule would pick for ``k = j``.

    Args:
        centres: [N, 3] camera centres (world).
        directions: [N, 3] unit viewing directions (world).
        k: how many to pick (at least 1).

    Returns:
        Up to ``min(k, N)`` distinct indices into the N cameras.
    """
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    c = np.asarray(centres, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    n = len(c)
    if n == 0:
        return []
    rel = c - c.mean(axis=0)
    spread = float(np.sqrt((rel**2).sum(axis=1).mean()))
    # Cameras at one spot (a panorama) have no position scale: only directions then count.
    pos = rel / spread if spread > 1e-12 * max(1.0, float(np.abs(c).max())) else np.zeros_like(c)
    feat = np.concatenate([pos, d], axis=1)
    first = int(np.argmin(((feat - feat.mean(axis=0)) ** 2).sum(axis=1)))
    picks = [first]
    nearest = np.linalg.norm(feat - feat[first], axis=1)
    while len(picks) < min(k, n):
        j = int(np.argmax(nearest))
        if nearest[j] <= 1e-9:
            break
        picks.append(j)
        nearest = np.minimum(nearest, np.linalg.norm(feat - feat[j], axis=1))
    return picks


def spread_subset(views: Views, k: int = DEFAULT_MAX_VIEWS) -> Views:
    """At most ``k`` of ``views`` spread out (:func:`spread_indices`), kept in file order.

    A list of ``k`` or fewer views comes back as it is; otherwise a note says how many of how
    many were kept and by what rule.
    """
    if len(views) <= k:
        return views
    centres = np.array([v.centre for v in views])
    dirs = np.array([v.direction for v in views])
    keep = sorted(spread_indices(centres, dirs, k))
    note = (
        f"{len(keep)} of {len(views)} cameras used, spread out by farthest-point sampling on "
        "camera centres and view directions"
    )
    return Views([views[i] for i in keep], views.source, (*views.notes, note))
