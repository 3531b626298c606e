"""Deprecated path, kept for one release: use phgs_cli.io.atomic."""

from phgs_cli.io.atomic import (
    TMP_TAG,
    atomic_output,
    install_signal_cleanup,
    publish,
    remove_stale,
    staged,
    temp_path,
)

__all__ = [
    "TMP_TAG",
    "atomic_output",
    "install_signal_cleanup",
    "publish",
    "remove_stale",
    "staged",
    "temp_path",
]
