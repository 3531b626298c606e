"""phgs: compact the dense Gaussian scenes written by single-view feed-forward models.

The library never imports typer or rich; only :mod:`phgs_cli.cli` does. The calls below are
loaded when first used, so that ``import phgs_cli`` imports neither numba nor torch; torch
comes only with the modules that render differentiably or refine.

Where each job lives: :mod:`phgs_cli.io` (files), :mod:`phgs_cli.reduce` (scores, merging,
pruning), :mod:`phgs_cli.raster` (rendering), :mod:`phgs_cli.refine` (the refiner),
:mod:`phgs_cli.pipeline` (compaction), :mod:`phgs_cli.evaluate` (metrics),
:mod:`phgs_cli.batch` (many scenes), :mod:`phgs_cli.synth` (synthetic scenes).
"""

from phgs_cli.errors import PhgsError
from phgs_cli.lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "GaussianSet": "phgs_cli.gaussians",
    "read_gaussians": "phgs_cli.io.ply",
    "write_gaussians": "phgs_cli.io.ply",
    "read_any": "phgs_cli.io.formats",
    "write_any": "phgs_cli.io.formats",
    "load_camera": "phgs_cli.io.camera",
    "load_image": "phgs_cli.io.image",
    "CompactOptions": "phgs_cli.options",
    "ReduceOptions": "phgs_cli.options",
    "SourceArgs": "phgs_cli.views.sources",
    "compact_file": "phgs_cli.pipeline",
    "compact_gaussians": "phgs_cli.pipeline",
    "compact_many": "phgs_cli.batch",
    "merge_reduce": "phgs_cli.reduce",
    "prune": "phgs_cli.reduce",
    "refine_gaussians": "phgs_cli.refine",
    "render_image": "phgs_cli.raster",
    "evaluate_gaussians": "phgs_cli.evaluate",
}

__all__ = ["PhgsError", "__version__", *sorted(_EXPORTS)]


__getattr__ = lazy_exports(__name__, _EXPORTS)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
