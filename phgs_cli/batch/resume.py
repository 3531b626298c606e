"""Is a row already done? The check behind ``phgs compact --manifest --skip-existing``.

A run killed halfway leaves finished outputs, and possibly a partial file (an output written
by a tool that does not rename, or copied in by hand). A row counts as done only when its
output's header parses, its vertex count is the count the row asks for, and (for binary
files) the file is exactly as long as that header says: the name alone proves nothing.
"""

from __future__ import annotations

from pathlib import Path

from phgs_cli.errors import PhgsError
from phgs_cli.io.ply.gaussian_io import binary_file_bytes
from phgs_cli.io.ply.header import MAX_HEADER_BYTES, PlyHeader, parse_header
from phgs_cli.pipeline import CompactOptions, default_output
from phgs_cli.reduce.sampling import keep_count


def output_complete(row: dict, options: CompactOptions) -> bool:
    """True when ``row``'s output is a complete PLY file holding the count the row asks for.

    Args:
        row: a manifest row (``ply``, optional ``output``).
        options: the row's options (``reduce``'s target; ``limits.drop_invalid``). Under a
            ``max_mb`` budget the count is the one a binary file of the output's shape holds.

    Returns:
        False for a missing, unreadable, truncated or padded output, or one of another count;
        also when the input cannot be read (the row then runs and reports why).
    """
    out = Path(row.get("output") or default_output(row["ply"]))
    try:
        header, body = _read_header(out)
        n_in = _vertex_count(_read_header(Path(row["ply"]))[0])
        n_out = _vertex_count(header)
        if header.format != "ascii" and out.stat().st_size != body + _body_bytes(header):
            return False
        expected = keep_count(
            n_in,
            keep=options.reduce.keep,
            count=options.reduce.count,
            max_mb=options.reduce.max_mb,
            fits=lambda max_bytes: _count_within(header, n_in, max_bytes),
        )
    except (OSError, PhgsError, ValueError):
        return False
    if options.limits.drop_invalid:
        # The count is taken of the finite Gaussians, which only reading the input tells.
        return 0 < n_out <= expected
    return n_out == expected


def _count_within(header: PlyHeader, n: int, max_bytes: int) -> int:
    """How many vertices, at most ``n``, a binary PLY file of ``header``'s shape holds in
    ``max_bytes`` (the count ``phgs compact --max-mb`` writes it with)."""
    from phgs_cli.io.formats.budget import largest_fitting

    if header.format == "ascii":
        raise ValueError("an ASCII file's count under a budget depends on its values")
    return largest_fitting(lambda k: binary_file_bytes(header, k), n, max_bytes)


def _read_header(path: Path) -> tuple[PlyHeader, int]:
    with open(path, "rb") as fh:
        head = fh.read(64 * 1024)
        if b"end_header" not in head:
            head += fh.read(MAX_HEADER_BYTES)
    return parse_header(head, str(path))


def _vertex_count(header: PlyHeader) -> int:
    vertex = header.element("vertex")
    if vertex is None:
        raise ValueError("no vertex element")
    return vertex.count


def _body_bytes(header: PlyHeader) -> int:
    """Bytes of a binary body with fixed-size rows; list properties cannot be sized."""
    total = 0
    for el in header.elements:
        if el.has_lists:
            raise ValueError(f"element {el.name} has list properties")
        total += el.count * el.dtype().itemsize
    return total


__all__ = ["output_complete"]
