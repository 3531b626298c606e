"""The PhGS recurrent refiner (paper Sec. 3.2): model, inference loop, weights, training.

Imports torch; only commands that refine import this package.
"""

from phgs_cli.refine.model import RefinerConfig, RefinerModel
from phgs_cli.refine.refine import refine_gaussians
from phgs_cli.refine.weights import default_weights_path, load_refiner, save_refiner

__all__ = [
    "RefinerConfig",
    "RefinerModel",
    "default_weights_path",
    "load_refiner",
    "refine_gaussians",
    "save_refiner",
]
