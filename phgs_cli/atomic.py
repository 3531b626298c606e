"""Write outputs through a temporary file and a rename, so no half file is ever left."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "wb"):
    """Yield a file object whose contents replace ``path`` only if the block succeeds.

    The temporary file lives in the destination folder so the final ``os.replace`` is atomic.
    On any exception (KeyboardInterrupt included) the temporary file is removed.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
