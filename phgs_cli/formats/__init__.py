"""Deprecated path, kept for one release: use phgs_cli.io.formats."""

from phgs_cli.io.formats import (
    FORMATS,
    PLY_FORMATS,
    UNSUPPORTED,
    Format,
    check_write_options,
    detect_format,
    format_for_output,
    format_from_name,
    format_names,
    losses,
    quantisation,
    read_any,
    write_any,
)

__all__ = [
    "FORMATS",
    "Format",
    "PLY_FORMATS",
    "UNSUPPORTED",
    "check_write_options",
    "detect_format",
    "format_for_output",
    "format_from_name",
    "format_names",
    "losses",
    "quantisation",
    "read_any",
    "write_any",
]
