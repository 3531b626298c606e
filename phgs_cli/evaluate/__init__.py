"""Judging a set against reference views: image metrics, scene scores, comparison renders.

The names below load their module when first used, so that ``phgs_cli.evaluate.metrics``
stays importable without the rasterizer.
"""

from importlib import import_module

_EXPORTS = {
    "evaluate": "phgs_cli.evaluate.quality",
    "evaluate_gaussians": "phgs_cli.evaluate.quality",
    "evaluate_many": "phgs_cli.evaluate.quality",
    "lpips_status": "phgs_cli.evaluate.quality",
}

__all__ = ["evaluate", "evaluate_gaussians", "evaluate_many", "lpips_status"]


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(mod), name)
