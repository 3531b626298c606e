"""What ``phgs stats`` says about a file's format: its name, version and quantisation."""

from __future__ import annotations

import os

from phgs_cli.io.formats import Format, quantisation


def as_ply(path: str, fmt: Format):
    """A compressed file read as the PLY header (with data) and Gaussians phgs would write
    for it in float32, so every ``.ply`` statistic applies to it unchanged."""
    from phgs_cli.io.formats import read_any
    from phgs_cli.io.ply import to_ply_header

    gs = read_any(path)
    return to_ply_header(gs), gs


def format_version(fmt: Format, path: str) -> str:
    """``spz v4``, ``sog v2``, or the format's name."""
    if fmt.name == "spz":
        from phgs_cli.io.formats.spz import file_version

        return f"spz v{file_version(path)}"
    if fmt.name == "sog":
        return "sog v2"
    return fmt.name


def format_fields(fmt: Format, path: str, n: int) -> dict:
    """``file_format`` (a name of :data:`phgs_cli.io.formats.FORMATS`), ``bytes_per_gaussian`` and
    ``quantisation`` (per parameter) of a file; for a non-PLY file also ``format`` (e.g.
    ``spz v4``) in place of the PLY encoding."""
    size = os.path.getsize(path)
    extra = {} if fmt.name == "ply" else {"format": format_version(fmt, path)}
    return {
        **extra,
        "file_format": fmt.name,
        "bytes_per_gaussian": size / n if n else None,
        "quantisation": quantisation(fmt) or {"all": "float32 (lossless)"},
    }
