"""Deprecated path, kept for one release: use phgs_cli.io.outputs."""

from phgs_cli.io.outputs import (
    check_output_path,
    check_outputs,
    same_file,
)

__all__ = [
    "check_output_path",
    "check_outputs",
    "same_file",
]
