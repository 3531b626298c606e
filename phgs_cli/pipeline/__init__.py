"""The compaction pipeline: read, score, sample, (refine), write, report.

:func:`compact_file` is what ``phgs compact`` runs for each scene (:mod:`.file`);
:func:`compact_gaussians` is the in-memory core for library users who already hold a
:class:`GaussianSet` (:mod:`.core`). :mod:`.output` names, checks and writes the outputs within
a budget, :mod:`.sources` resolves the source views; the report's keys are
:mod:`phgs_cli.report`'s.
"""

from phgs_cli.gaussians import check_valid
from phgs_cli.options import METHODS, CompactOptions
from phgs_cli.pipeline.core import Stage, compact_gaussians, default_refine_steps
from phgs_cli.pipeline.file import compact_file
from phgs_cli.pipeline.output import check_output, default_output
from phgs_cli.pipeline.sources import resolve_camera

# check_valid lives with GaussianSet, CompactOptions with its parts in phgs_cli.options; the
# pipeline re-exports them.
__all__ = [
    "METHODS",
    "CompactOptions",
    "Stage",
    "check_output",
    "check_valid",
    "compact_file",
    "compact_gaussians",
    "default_output",
    "default_refine_steps",
    "resolve_camera",
]
