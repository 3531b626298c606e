"""A cold kernel cache compiled in the background while ``phgs compact`` works, announced
in one stderr line."""

from __future__ import annotations

import sys

# Rough first-compile seconds of each kernel group on a 2-core machine (docs/first-run.md).
_COMPILE_S = {"merge": 10, "raster": 12}


def warming(stage, opts, quiet: bool):
    """``stage``, which also starts a cold cache's background compile (and says so) once the
    inputs are read and valid: a refused input gets its one error line and nothing else."""
    started = [False]

    def wrapped(name: str) -> None:
        if name != "read" and not started[0]:
            started[0] = True
            _announce_cold_cache(opts, quiet)
        stage(name)

    return wrapped


def _announce_cold_cache(opts, quiet: bool) -> None:
    """Start the background compile of a cold cache and say so in one stderr line."""
    from phgs_cli import warmup

    cold = warmup.start(
        fit=opts.fit.fits or opts.refiner.check, merge=opts.reduce.method == "merge"
    )
    if cold is None or quiet:
        return
    secs = [_COMPILE_S[g] for g in cold.groups]
    about = max(secs) if cold.background else sum(secs)
    where = f"; cached in {cold.folder}" if cold.folder else ""
    sys.stderr.write(f"phgs: compiling phgs's CPU kernels once, about {about} s{where}\n")
