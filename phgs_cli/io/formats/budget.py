"""How many Gaussians fit a budget of file bytes, in the format the file is written in.

For ``.ply`` (binary), ``.compressed.ply`` and ``.splat`` the size of a file follows from the
count alone, so the count is exact. The size of ``.spz``, ``.sog`` and ASCII ``.ply`` files
depends on the values too: their count comes from encoding random subsets of the set with
the format's own writer, and whoever writes the reduced set checks the file against the
budget (:func:`phgs_cli.pipeline.compact_file` reduces again with fewer Gaussians when it is
over).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.formats import Format, write_any

# Measured formats: at most this many encodings, and a count whose sample fills this share of
# the budget is taken without another.
MEASURE_TRIES = 6
CLOSE_ENOUGH = 0.98
SAMPLE = 4096  # the first sample's size: a per-Gaussian figure without encoding everything

__all__ = ["count_within", "exact_bytes", "largest_fitting"]


def exact_bytes(gs: GaussianSet, fmt: Format, n: int, *, ply_format: str | None = None):
    """Bytes of the ``fmt`` file of ``n`` Gaussians shaped like ``gs`` (SH degree, extra
    properties and elements), or None where the size depends on the values."""
    if fmt.name == "ply":
        from phgs_cli.io.ply.gaussian_io import file_bytes

        return file_bytes(gs, n, format=ply_format)
    if fmt.name == "splat":
        from phgs_cli.io.formats.splat import file_bytes

        return file_bytes(n)
    if fmt.name == "compressed.ply":
        from phgs_cli.io.formats.compressed_ply import file_bytes

        return file_bytes(n, gs.sh_rest.shape[1])
    return None


def count_within(
    gs: GaussianSet,
    fmt: Format,
    max_bytes: int,
    *,
    shape: Callable[[GaussianSet], GaussianSet] | None = None,
    spz_version: int = 4,
    ply_format: str | None = None,
    seed: int = 0,
) -> int:
    """The most Gaussians, at most ``len(gs)``, whose ``fmt`` file fits ``max_bytes``.

    Args:
        gs: the set the output is a reduction of.
        fmt: the output's format.
        max_bytes: the budget in bytes.
        shape: makes a part of ``gs`` what the output keeps of it (fewer SH bands, no
            normals); applied to the few Gaussians measured, never to all of ``gs``.
        spz_version, ply_format: the writer's options.
        seed: the random subsets' seed (measured formats).

    Raises:
        UsageError: not even one Gaussian fits.
    """

    def shaped(part: GaussianSet) -> GaussianSet:
        part = part if shape is None else shape(part)
        if part.sh_degree > fmt.max_sh_degree:
            part = part.with_sh_degree(fmt.max_sh_degree)  # as the writer stores it
        return part

    one = shaped(gs.subset(np.arange(1)))
    if exact_bytes(one, fmt, 1, ply_format=ply_format) is not None:
        size = lambda n: exact_bytes(one, fmt, n, ply_format=ply_format)  # noqa: E731
        _refuse_below_one(size(1), fmt, max_bytes)
        return largest_fitting(size, len(gs), max_bytes)
    return _measured_count(gs, shaped, fmt, max_bytes, spz_version, ply_format, seed)


def _refuse_below_one(one: int, fmt: Format, max_bytes: int) -> None:
    if one > max_bytes:
        raise UsageError(
            f"--max-mb {max_bytes / 1e6:g} is below the smallest {fmt.name} file of this scene "
            f"({one:,} bytes, one Gaussian)"
        )


def largest_fitting(size: Callable[[int], int], n: int, max_bytes: int) -> int:
    """The largest count in 1..n whose ``size`` (growing with the count) fits, by bisection;
    1 fits."""
    lo, hi = 1, n
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if size(mid) <= max_bytes:
            lo = mid
        else:
            hi = mid - 1
    return lo


def _measured_count(gs, shaped, fmt, max_bytes, spz_version, ply_format, seed) -> int:
    """Secant steps on the encoded size of random subsets of ``gs``: the largest count seen
    to fit."""
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(prefix="phgs-budget-") as tmp:
        path = Path(tmp) / f"sample{fmt.extensions[0]}"

        def size(n: int) -> int:
            idx = np.sort(rng.choice(len(gs), n, replace=False)) if n < len(gs) else None
            part = shaped(gs if idx is None else gs.subset(idx))
            return write_any(part, path, fmt, spz_version=spz_version, ply_format=ply_format)

        one = size(1)
        _refuse_below_one(one, fmt, max_bytes)
        n = min(len(gs), SAMPLE)
        best, too_many = 1, len(gs) + 1
        for _ in range(MEASURE_TRIES):
            if n <= best or n >= too_many:
                break
            got = size(n)
            if got <= max_bytes:
                best = n
                if n == len(gs) or got >= CLOSE_ENOUGH * max_bytes:
                    break
            else:
                too_many = n
            # Affine in the count through one Gaussian's file and this one's, aiming a little
            # under the budget, since another subset of the same count may come out larger.
            per = max(got - one, 1) / max(n - 1, 1)
            n = 1 + int((CLOSE_ENOUGH * max_bytes - one) / per)
            n = max(best + 1, min(n, too_many - 1, len(gs)))
        return best
