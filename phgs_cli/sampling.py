"""Deprecated path, kept for one release: use phgs_cli.reduce.sampling."""

from phgs_cli.reduce.sampling import (
    keep_count,
    stratified_uniform_sample,
    weighted_sample,
)

__all__ = [
    "keep_count",
    "stratified_uniform_sample",
    "weighted_sample",
]
