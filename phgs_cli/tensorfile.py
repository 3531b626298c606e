"""Deprecated path, kept for one release: use phgs_cli.io.tensorfile."""

from phgs_cli.io.tensorfile import (
    CONVERT_HINT,
    MAX_HEADER_BYTES,
    is_pickle,
    load_tensors,
    metadata,
    read_header,
    shapes,
)

__all__ = [
    "CONVERT_HINT",
    "MAX_HEADER_BYTES",
    "is_pickle",
    "load_tensors",
    "metadata",
    "read_header",
    "shapes",
]
