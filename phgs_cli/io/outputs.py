"""Output paths checked before any work: never an input, never another output, never a device.

A run lists its inputs and outputs once; :func:`check_outputs` compares them as files (the
same inode through another spelling, a symlink or a hard link counts as the same file), and
refuses an output that is a folder, a device, a FIFO or a socket, whose folder is missing or
not writable, or that exists without ``--force``.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from phgs_cli.errors import OutputError
from phgs_cli.io.atomic import temp_path


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file: the same inode when both exist, else the same
    resolved path (symlinks and ``..`` followed)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def _kind(mode: int) -> str | None:
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_output_path(path: str | Path, force: bool, label: str = "output") -> Path:
    """One output on its own: a regular file or absent, in a writable folder.

    Raises:
        OutputError: the path cannot or may not be written.
    """
    out = Path(path)
    try:
        st = out.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"cannot use as {label}: {exc.strerror}", out) from None
    if st is not None:
        kind = _kind(st.st_mode)
        if kind is not None:
            raise OutputError(f"{label} is {kind}; phgs writes only regular files", out)
    parent = out.parent
    if not parent.is_dir():
        raise OutputError(f"{label} folder {str(parent)!r} does not exist", out)
    # A dangling symlink is a name that exists too: publishing would fail on it after the work.
    if (st is not None or out.is_symlink()) and not force:
        raise OutputError(f"{label} exists (pass --force to overwrite)", out)
    _probe_writable(out, label)
    return out


def _probe_writable(out: Path, label: str) -> None:
    # Create and remove a temporary file now: a read-only folder or file system fails here,
    # before the work, and not after it (root passes os.access checks on read-only mounts).
    probe = temp_path(out)
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except OSError as exc:
        raise OutputError(f"cannot write in the {label} folder: {exc.strerror}", out) from None
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_outputs(
    inputs: Iterable[str | Path | None],
    outputs: Iterable[tuple],
    force: bool,
) -> list[Path]:
    """Check a run's outputs against each other and against every input, before any work.

    Args:
        inputs: the files the run reads (None entries are skipped).
        outputs: ``(path, label)`` or ``(path, label, may_exist)``; label names the option
            in messages (``output``, ``report``, ``log``...), ``may_exist`` overrides
            ``force`` for that output. None paths are skipped.
        force: allow replacing existing regular files.

    Returns:
        The output paths, in order.

    Raises:
        OutputError: an output is an input, two outputs are one file, or an output is not
            writable (see :func:`check_output_path`).
    """
    ins = [Path(p) for p in inputs if p is not None]
    done: list[tuple[Path, str]] = []
    for path, label, *may_exist in outputs:
        if path is None:
            continue
        out = Path(path)
        for src in ins:
            if same_file(out, src):
                raise OutputError(f"{label} is the input {src}; inputs are never modified", out)
        for prev, prev_label in done:
            if same_file(out, prev):
                raise OutputError(f"{label} is the same file as the {prev_label} ({prev})", out)
        check_output_path(out, may_exist[0] if may_exist else force, label)
        done.append((out, label))
    return [p for p, _ in done]
