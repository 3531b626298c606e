"""How the merge decimator works: :class:`MergeOptions`.

This module imports no numba (the merge's kernels are in :mod:`phgs_cli.reduce.merge` and the
modules it imports), so the options and their defaults load with the command line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.errors import UsageError

# The merge costs :class:`MergeOptions` accepts (:mod:`phgs_cli.reduce.merge_costs`).
COSTS = ("kl", "l2")
# The last pass, where it merges at most this share of the set (as at r = 0.5 and 0.25), lists
# ``MergeOptions.final_neighbours`` partners: a few merges need few candidates, and with the
# full lists such a pass cost as much as a full one (docs/how-it-works.md).
FINAL_PASS_SHARE = 0.125


@dataclass(frozen=True)
class MergeOptions:
    """How the merge decimator works.

    Attributes:
        neighbours: candidate partners per Gaussian (k of the k-d tree query).
        edge_weight: merge cost multiplier per unit of source-image edge response at the
            pair's pixels (``cost * (1 + edge_weight * E)``); 0 ignores the image.
        pass_share: the most of the current set merged in one pass (0 < share <= 0.5).
        depth_power: the cost is divided by the pair's source-camera depth to this power.
            The field error grows with a splat's world size, and a single view's far
            splats are large in the world but no larger on screen: 0 scores in the world
            (as splat-transform does), larger values spend the budget more evenly over the
            image.
        cost: ``kl``: how far the merged Gaussian is from the pair's mixture as densities
            (KL divergence, scale-free) plus the squared difference of their colour and SH
            coefficients; ``l2``: the squared L2 distance between the emitted fields (grows
            with splat size) plus a small colour term.
        final_neighbours: candidate partners per Gaussian in the last pass, where it is not
            the first and merges at most ``FINAL_PASS_SHARE`` of the set (at most
            ``neighbours``).
    """

    neighbours: int = 8
    edge_weight: float = 16.0
    pass_share: float = 0.5
    depth_power: float = 0.0
    cost: str = "kl"
    final_neighbours: int = 4

    def __post_init__(self):
        if not 1 <= self.neighbours <= 64:
            raise UsageError(f"merge neighbours must be 1..64, got {self.neighbours}")
        if not 1 <= self.final_neighbours <= 64:
            raise UsageError(f"merge final neighbours must be 1..64, got {self.final_neighbours}")
        if not (np.isfinite(self.edge_weight) and self.edge_weight >= 0):
            raise UsageError(f"merge edge weight must be >= 0, got {self.edge_weight}")
        if not 0 < self.pass_share <= 0.5:
            raise UsageError(f"merge pass share must be in (0, 0.5], got {self.pass_share}")
        if self.cost not in COSTS:
            raise UsageError(f"merge cost must be kl or l2, got {self.cost!r}")
        if not (np.isfinite(self.depth_power) and 0 <= self.depth_power <= 4):
            raise UsageError(f"merge depth power must be in [0, 4], got {self.depth_power}")


def pass_budget(options: MergeOptions, n: int, m: int) -> int:
    """The most merges a pass over ``n`` Gaussians merging towards ``m`` may make: the
    ``pass_share`` of ``n`` (at least one), never past ``m``."""
    return min(n - m, max(1, int(n * options.pass_share)))


def pass_neighbours(options: MergeOptions, n: int, m: int) -> int:
    """Candidate partners per Gaussian for a pass after the first over ``n`` Gaussians
    merging towards ``m``: ``final_neighbours`` where it is the last pass (its budget
    reaches ``m``) and merges at most ``FINAL_PASS_SHARE`` of ``n``, else ``neighbours``
    (never more than ``n - 1``)."""
    left = n - m
    k = options.neighbours
    if pass_budget(options, n, m) == left and left <= n * FINAL_PASS_SHARE:
        k = min(k, options.final_neighbours)
    return min(k, n - 1)
