"""Moved to :mod:`phgs_cli.reduce.scores`; this path stays importable for one release."""

from phgs_cli.reduce.scores import *  # noqa: F401,F403
from phgs_cli.reduce.scores import DESCRIPTIONS, SCORES, SELECTORS, ScoreContext  # noqa: F401
