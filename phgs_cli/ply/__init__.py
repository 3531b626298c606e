"""Deprecated path, kept for one release: use phgs_cli.io.ply."""

from phgs_cli.io.ply import *  # noqa: F403 - exactly its __all__
from phgs_cli.io.ply import __all__  # noqa: F401
