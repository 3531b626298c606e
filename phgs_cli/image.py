"""Deprecated path, kept for one release: use phgs_cli.io.image."""

from phgs_cli.io.image import (
    DEFAULT_MAX_MEGAPIXELS,
    WORK_MAX_SIDE,
    fit_long_side,
    grayscale,
    header_size,
    load_image,
    megapixels,
    save_image,
)

__all__ = [
    "DEFAULT_MAX_MEGAPIXELS",
    "WORK_MAX_SIDE",
    "fit_long_side",
    "grayscale",
    "header_size",
    "load_image",
    "megapixels",
    "save_image",
]
