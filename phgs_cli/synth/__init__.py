"""The procedural single-view benchmark: ray-cast rooms and a simulated K-per-pixel backbone.

The names below load their module when first used, so that the command line reads
:mod:`phgs_cli.synth.defaults` without importing the generator.
"""

from phgs_cli.lazy import lazy_exports

_EXPORTS = {
    "DEFAULT_SIZE": "phgs_cli.synth.defaults",
    "PRESETS": "phgs_cli.synth.defaults",
    "SPLITS": "phgs_cli.synth.splits",
    "generate_scene": "phgs_cli.synth.generate",
    "generate_split": "phgs_cli.synth.generate",
    "split_of": "phgs_cli.synth.splits",
    "split_seeds": "phgs_cli.synth.splits",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)
