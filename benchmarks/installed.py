"""Make the timed processes start like an installed phgs."""

from __future__ import annotations

import compileall
from pathlib import Path

import phgs_cli


def byte_compile() -> None:
    """Write phgs_cli's .pyc files, as ``pip install`` does at install time.

    Without them (an editable install run with ``PYTHONDONTWRITEBYTECODE=1``, as on the
    development VM) every process recompiles every phgs module: ~30 ms of each start-up that
    no installed copy pays.
    """
    compileall.compile_dir(Path(phgs_cli.__file__).parent, quiet=1)
