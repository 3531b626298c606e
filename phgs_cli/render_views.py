"""Deprecated path, kept for one release: use phgs_cli.evaluate.render_views."""

from phgs_cli.evaluate.render_views import (
    colorize_depth,
    comparison_sheet,
)

__all__ = [
    "colorize_depth",
    "comparison_sheet",
]
