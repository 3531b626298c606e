"""Moved to :mod:`phgs_cli.reduce.sampling`; this path stays importable for one release."""

from phgs_cli.reduce.sampling import *  # noqa: F401,F403
