"""phgs: compact the dense Gaussian scenes written by single-view feed-forward models.

The library never imports typer or rich; only :mod:`phgs_cli.cli` does. Torch is imported
lazily by the modules that render or refine, so reading, scoring and pruning stay light.
"""

__version__ = "0.1.0"

from phgs_cli.errors import PhgsError  # noqa: E402

__all__ = ["PhgsError", "__version__"]
