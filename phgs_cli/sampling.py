"""Deprecated path, kept for one release: use phgs_cli.reduce.sampling."""

from phgs_cli.reduce.sampling import (
    budget_bytes,
    keep_count,
    stratified_uniform_sample,
    weighted_sample,
)

__all__ = [
    "budget_bytes",
    "keep_count",
    "stratified_uniform_sample",
    "weighted_sample",
]
