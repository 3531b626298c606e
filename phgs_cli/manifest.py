"""Deprecated path, kept for one release: use phgs_cli.io.manifest."""

from phgs_cli.io.manifest import (
    COLUMNS,
    PATH_COLUMNS,
    check_manifest_report,
    mark_conflicts,
    read_manifest,
    row_output,
)

__all__ = [
    "COLUMNS",
    "PATH_COLUMNS",
    "check_manifest_report",
    "mark_conflicts",
    "read_manifest",
    "row_output",
]
