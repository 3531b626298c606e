"""Reducing a set to ``m`` Gaussians: by merging neighbours (the default) or by pruning.

The merge's names load :mod:`.merge` when first used: it imports numba and pykdtree, which
``phgs stats`` (through :mod:`phgs_cli.reduce.pixels`) does not need. :class:`MergeOptions`
(numba-free), :func:`prune` and :func:`merge_for_view` (which loads the merge only when
called) are imported here; ``prune`` shares its name with its module.
"""

from importlib import import_module

from phgs_cli.reduce.guided import merge_for_view
from phgs_cli.reduce.merge_options import MergeOptions
from phgs_cli.reduce.prune import prune

_MERGE = ("MergeResult", "merge_reduce")

__all__ = [*_MERGE, "MergeOptions", "merge_for_view", "prune"]


def __getattr__(name: str):
    if name in _MERGE:
        return getattr(import_module(f"{__name__}.merge"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
