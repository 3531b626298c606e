"""Deprecated path, kept for one release: use phgs_cli.pipeline."""

from phgs_cli.pipeline import *  # noqa: F403
from phgs_cli.pipeline import __all__  # noqa: F401
