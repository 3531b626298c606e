"""Reducing a set to ``m`` Gaussians: by merging neighbours (the default) or by pruning."""

from phgs_cli.reduce.merge import MergeOptions, MergeResult, merge_reduce
from phgs_cli.reduce.prune import prune

__all__ = ["MergeOptions", "MergeResult", "merge_reduce", "prune"]
