"""Deprecated path, kept for one release: use phgs_cli.pipeline."""

from phgs_cli.pipeline import (
    METHODS,
    CompactOptions,
    Stage,
    check_options,
    check_output,
    check_valid,
    compact_file,
    compact_gaussians,
    default_output,
    default_refine_steps,
    resolve_camera,
)

__all__ = [
    "CompactOptions",
    "METHODS",
    "Stage",
    "check_options",
    "check_output",
    "check_valid",
    "compact_file",
    "compact_gaussians",
    "default_output",
    "default_refine_steps",
    "resolve_camera",
]
