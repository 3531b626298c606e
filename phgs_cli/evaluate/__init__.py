"""Judging a set against reference views: image metrics, scene scores, comparison renders.

The names below load their module when first used, so that ``phgs_cli.evaluate.metrics``
stays importable without the rasterizer.
"""

from phgs_cli.lazy import lazy_exports

_EXPORTS = {
    "evaluate": "phgs_cli.evaluate.quality",
    "evaluate_gaussians": "phgs_cli.evaluate.quality",
    "evaluate_many": "phgs_cli.evaluate.quality",
    "lpips_status": "phgs_cli.evaluate.quality",
}

__all__ = ["evaluate", "evaluate_gaussians", "evaluate_many", "lpips_status"]


__getattr__ = lazy_exports(__name__, _EXPORTS)
