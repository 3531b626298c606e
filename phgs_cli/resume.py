"""Deprecated path, kept for one release: use phgs_cli.batch.resume."""

from phgs_cli.batch.resume import *  # noqa: F403 - exactly its __all__
from phgs_cli.batch.resume import __all__  # noqa: F401
