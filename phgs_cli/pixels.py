"""Deprecated path, kept for one release: use phgs_cli.reduce.pixels."""

from phgs_cli.reduce.pixels import (
    KNOWN_GRIDS,
    SourcePixels,
    grid_layers,
    grid_shape,
    source_pixels,
)

__all__ = [
    "KNOWN_GRIDS",
    "SourcePixels",
    "grid_layers",
    "grid_shape",
    "source_pixels",
]
