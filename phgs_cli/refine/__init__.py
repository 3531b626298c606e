"""The PhGS recurrent refiner (paper Sec. 3.2): model, inference loop, weights, training.

The model, the loop and training import torch; they are imported when first used, so that
reading a weights file's metadata (:func:`read_metadata`, :func:`default_steps_for`) does
not pay for torch.
"""

from phgs_cli.lazy import lazy_exports

_EXPORTS = {
    "RefinerConfig": "config",
    "RefinerModel": "model",
    "RefineResult": "refine",
    "refine_gaussians": "refine",
    "default_steps_for": "weights",
    "default_weights_path": "weights",
    "load_refiner": "weights",
    "load_refiner_shared": "weights",
    "read_metadata": "weights",
    "save_refiner": "weights",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)
