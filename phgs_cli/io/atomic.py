"""Publish outputs whole or not at all, and never over a file that appeared meanwhile.

Every output is written to a temporary file in its destination folder, named
``.NAME.phgs-tmp-PID-RAND`` so that a later run can recognise (and remove) one left by a
process that died, then published: without overwrite by ``os.link`` (which fails if the name
exists, even when another process created it a moment ago), with overwrite by ``os.replace``.
On any exception, and on SIGTERM / SIGHUP once :func:`install_signal_cleanup` ran, the
temporary file is removed.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import secrets
import signal
from collections.abc import Iterator
from pathlib import Path

from phgs_cli.errors import OutputError, PhgsError

TMP_TAG = ".phgs-tmp-"
_LIVE: set[str] = set()  # temporary files this process has open, removed on a signal


def _stem(path: Path) -> str:
    # Keep temporary names under the 255-byte limit, whatever the output's name.
    return f".{path.name[:120]}{TMP_TAG}"


def temp_path(path: str | Path) -> Path:
    """A fresh temporary name beside ``path``, recognisable as this process's."""
    path = Path(path)
    return path.with_name(f"{_stem(path)}{os.getpid()}-{secrets.token_hex(4)}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def remove_stale(path: str | Path) -> list[Path]:
    """Remove temporary files for ``path`` left by processes that no longer run.

    Returns:
        The files removed.
    """
    path = Path(path)
    stem = _stem(path)
    removed = []
    # ".NAME.phgs-tmp-PID-RAND", and "..NAME.phgs-tmp-PID-RAND.phgs-tmp-PID-RAND" that a
    # writer given the temporary name (write_gaussians inside staged) makes beside it.
    for prefix in (stem, "." + stem):
        for name in glob.glob(glob.escape(str(path.parent / prefix)) + "*"):
            pid = Path(name).name[len(prefix) :].split("-", 1)[0]
            if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                with contextlib.suppress(OSError):
                    os.unlink(name)
                    removed.append(Path(name))
    return removed


def publish(tmp: str | Path, path: str | Path, overwrite: bool) -> None:
    """Move the finished ``tmp`` to ``path``; without ``overwrite`` never replace a file.

    Raises:
        OutputError: ``path`` exists (and ``overwrite`` is off), or it cannot be written.
    """
    tmp, path = str(tmp), Path(path)
    try:
        if overwrite:
            os.replace(tmp, path)
            return
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise OutputError(
                "output exists (written by another process meanwhile?); pass --force to overwrite",
                path,
            ) from None
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            # No hard links here (FAT, some network file systems): claim the name
            # exclusively, then replace the empty placeholder.
            try:
                os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            except FileExistsError:
                raise OutputError("output exists; pass --force to overwrite", path) from None
            os.replace(tmp, path)
            return
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror}", path) from None


@contextlib.contextmanager
def staged(path: str | Path, overwrite: bool) -> Iterator[Path]:
    """Yield a temporary path for a writer that takes a file name; publish it on success.

    The writer must create the yielded path (it does not exist yet).
    """
    path = Path(path)
    remove_stale(path)
    tmp = temp_path(path)
    _LIVE.add(str(tmp))
    try:
        yield tmp
        publish(tmp, path, overwrite)
    except OSError as exc:
        if isinstance(exc, PhgsError):
            raise
        raise OutputError(f"cannot write: {exc.strerror}", path) from None
    finally:
        _LIVE.discard(str(tmp))
        with contextlib.suppress(OSError):
            os.unlink(tmp)


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "wb", overwrite: bool = True):
    """Yield a file object whose contents become ``path`` only if the block succeeds.

    Args:
        path: the destination.
        mode: ``"wb"`` or ``"w"``.
        overwrite: replace an existing ``path`` (the library default); off (what the CLI
            passes without ``--force``), an existing one, even one that appeared while this
            was written, is an error and is left as it is.

    Raises:
        OutputError: the file cannot be written (full disk, file-size limit, read-only
            folder) or exists without ``overwrite``.
    """
    path = Path(path)
    with staged(path, overwrite) as tmp:
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except OSError as exc:
            raise OutputError(f"cannot write in its folder: {exc.strerror}", path) from None
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def _on_signal(signum, _frame) -> None:
    for name in list(_LIVE):
        with contextlib.suppress(OSError):
            os.unlink(name)
    _LIVE.clear()
    # Die of the same signal, as the default action would, so callers see why.
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def install_signal_cleanup() -> None:
    """Remove this process's temporary files on SIGTERM and SIGHUP (SIGINT raises
    KeyboardInterrupt, which the context managers handle). Main thread only."""
    for sig in (signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError, OSError):
            signal.signal(sig, _on_signal)
    # A file-size limit (ulimit -f) makes writes fail with EFBIG instead of killing the
    # process, so the temporary file is removed and the error reported.
    if hasattr(signal, "SIGXFSZ"):
        with contextlib.suppress(ValueError, OSError):
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
