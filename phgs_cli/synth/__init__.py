"""The procedural single-view benchmark: ray-cast rooms and a simulated K-per-pixel backbone."""

from phgs_cli.synth.generate import DEFAULT_SIZE, PRESETS, generate_scene, generate_split
from phgs_cli.synth.splits import SPLITS, split_of, split_seeds

__all__ = [
    "DEFAULT_SIZE",
    "PRESETS",
    "SPLITS",
    "generate_scene",
    "generate_split",
    "split_of",
    "split_seeds",
]
