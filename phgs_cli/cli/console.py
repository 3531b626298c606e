"""Shared output helpers: human output on stderr, data on stdout."""

from __future__ import annotations

import contextlib
import json
import os
import sys


class _Stderr:
    """rich's stderr Console, created on first use: importing rich costs about as much as
    ``phgs stats --json`` spends on a whole file, and --json/--quiet runs never need it."""

    _console = None

    def __getattr__(self, name):
        if _Stderr._console is None:
            from rich.console import Console

            # Piped stderr (logs, CI) gets a wide layout instead of rich's 80-column default.
            width = None if sys.stderr.isatty() else int(os.environ.get("COLUMNS", "120"))
            _Stderr._console = Console(stderr=True, highlight=False, width=width)
        return getattr(_Stderr._console, name)


err = _Stderr()


def stderr_console():
    """The rich Console behind ``err``: rich's Progress enters it as a context manager, which
    a proxy that forwards only attribute look-ups cannot be."""
    err.is_terminal  # noqa: B018 - creates the console
    return _Stderr._console


def print_json(doc) -> None:
    """Exactly one JSON document on stdout (NaN and infinities, e.g. the PSNR of identical
    images, become null: strict JSON has no such numbers)."""
    write_stdout(json.dumps(finite_json(doc), indent=2, default=json_default) + "\n")


def write_stdout(text: str) -> None:
    """Write data to stdout and flush it.

    Raises:
        BrokenPipeError: the reader went away (the CLI exits quietly).
        OutputError: stdout cannot take it (a full disk, ``>/dev/full``, a file-size limit).
    """
    from phgs_cli.errors import OutputError

    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        silence_stdout()
        raise OutputError(f"cannot write: {exc.strerror}", "stdout") from None


def silence_stdout() -> None:
    """Point stdout at /dev/null: what it still buffers would fail again at exit."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def finite_json(o):
    import math

    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    return o


def json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.2f} {unit}"
        n /= 1000.0
    return f"{n} B"


@contextlib.contextmanager
def stages(enabled: bool, total: int, label: str = "phgs"):
    """A progress bar on stderr advanced by calling the yielded ``stage(name)``.

    Disabled (a no-op) for ``--quiet``/``--json`` or when stderr is not a terminal.
    """
    if not enabled or not err.is_terminal:
        yield lambda _name: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=stderr_console(),
        transient=True,
    ) as progress:
        task = progress.add_task(label, total=total)
        first = [True]

        def stage(name: str) -> None:
            if not first[0]:
                progress.advance(task)
            first[0] = False
            progress.update(task, description=f"{label}: {name}")

        yield stage
