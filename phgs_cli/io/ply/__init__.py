"""Owner of the PLY format: read and write Gaussian sets in every backbone layout."""

from phgs_cli.io.ply.gaussian_io import (
    gaussians_from_ply,
    read_gaussians,
    read_ply,
    to_ply_header,
    write_gaussians,
)
from phgs_cli.io.ply.header import PlyElement, PlyHeader, PlyProperty

__all__ = [
    "PlyElement",
    "PlyHeader",
    "PlyProperty",
    "gaussians_from_ply",
    "read_gaussians",
    "read_ply",
    "to_ply_header",
    "write_gaussians",
]
