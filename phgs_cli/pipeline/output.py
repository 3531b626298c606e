"""The outputs of one scene: their names, the checks before any work, and the writes within
a ``--max-mb`` budget."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

from phgs_cli.errors import OutputError, UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.atomic import staged
from phgs_cli.options import CompactOptions
from phgs_cli.reduce.sampling import budget_bytes


def default_output(ply_path: str | Path) -> Path:
    """``scene.ply`` -> ``scene.compact.ply`` beside the input (``scene.spz`` ->
    ``scene.compact.spz``: the input's format)."""
    from phgs_cli.io.formats import detect_format

    p = Path(ply_path)
    ext = next(
        (e for e in detect_format(p).extensions if p.name.lower().endswith(e)), p.suffix or ".ply"
    )
    stem = p.name[: len(p.name) - len(ext)] if p.name.lower().endswith(ext) else p.stem
    return p.with_name(f"{stem}.compact{ext}")


def check_output(
    ply_path: str | Path,
    out_path: str | Path,
    force: bool,
    *,
    inputs: tuple = (),
    report: str | Path | None = None,
) -> Path:
    """Refuse the outputs of one scene before any work (:func:`phgs_cli.io.outputs.check_outputs`):
    the output .ply and ``report`` against the input .ply, ``inputs`` (image, camera, weights)
    and each other.

    Raises:
        OutputError: an output cannot or may not be written.
    """
    from phgs_cli.io.outputs import check_outputs

    outs = check_outputs([ply_path, *inputs], [(out_path, "output"), (report, "report")], force)
    return outs[0]


def count_within_budget(gs: GaussianSet, options: CompactOptions, max_bytes: int) -> int:
    """How many Gaussians of ``gs``, as the output keeps them, the output's format (ply when
    none is set) holds in a file of ``max_bytes``."""
    from phgs_cli.io.formats import format_from_name
    from phgs_cli.io.formats.budget import count_within

    wo = options.output

    def shaped(part: GaussianSet) -> GaussianSet:
        part = part if wo.sh_degree is None else part.with_sh_degree(wo.sh_degree)
        return part.without_normals() if wo.drop_normals else part

    fmt = format_from_name(wo.format or "ply")
    return count_within(
        gs, fmt, max_bytes, shape=shaped, spz_version=wo.spz_version, ply_format=wo.ply_format,
        seed=options.reduce.seed,
    )  # fmt: skip


def _written(out: GaussianSet, fmt) -> GaussianSet:
    """``out`` as ``fmt`` stores it."""
    if out.layout == "sharp":
        from phgs_cli.io.ply.sharp import with_sharp_disparity

        out = with_sharp_disparity(out)  # SHARP's writer derives it from the set it writes
    if out.sh_degree > fmt.max_sh_degree:
        out = out.with_sh_degree(fmt.max_sh_degree)  # so C and sh_degree report what is stored
    return out


# How often a file over its --max-mb budget (a format whose size depends on the values) is
# made again with fewer Gaussians, and the share of the measured ratio aimed at each time.
BUDGET_TRIES = 4
BUDGET_AIM = 0.99


def write_within(gs, image, camera, options, stage, out, report, tmp, path, fmt, views=None):
    """Write ``out`` to ``tmp``; a file over the ``--max-mb`` budget is reduced again with
    fewer Gaussians (in proportion to how far over it was) and written again.

    Returns:
        The set written (as :func:`_written`), its report and the file's bytes.

    Raises:
        UsageError: still over the budget after :data:`BUDGET_TRIES` reductions.
    """
    from phgs_cli.pipeline.core import compact_gaussians, finite_or_unrefined

    red = options.reduce
    budget = None if red.max_mb is None else budget_bytes(red.max_mb)
    for _ in range(BUDGET_TRIES):
        written = _written(out, fmt)
        size = _write_out(written, tmp, path, fmt, options)
        if budget is None or size <= budget:
            return written, report, size
        m = min(len(out) - 1, math.floor(len(out) * budget / size * BUDGET_AIM))
        if m < 1:
            break
        stage("reduce again")
        fewer = replace(options, reduce=replace(red, max_mb=None, count=m))
        out, report = compact_gaussians(gs, image, camera, fewer, stage, views=views)
        out, report = finite_or_unrefined(gs, image, camera, fewer, stage, out, report, views)
    raise UsageError(
        f"--max-mb {red.max_mb:g}: the {fmt.name} file of {len(out):,} Gaussians is {size:,} "
        "bytes, and fewer did not fit either; allow more"
    )


def _write_out(gs: GaussianSet, tmp: Path, path: Path, fmt, options: CompactOptions) -> int:
    """Write ``gs`` in ``fmt`` to the temporary ``tmp``; errors name the output ``path``."""
    from phgs_cli.io.formats import write_any

    try:
        out = options.output
        return write_any(gs, tmp, fmt, spz_version=out.spz_version, ply_format=out.ply_format)
    except OutputError as exc:  # it names the temporary file
        raise OutputError(exc.message, path) from None


def report_stage(path: str | Path | None, force: bool):
    """A temporary path for the report (published on success), or None without one."""
    import contextlib

    return contextlib.nullcontext() if path is None else staged(path, overwrite=force)


def write_report(tmp: Path, doc: dict, path: str | Path) -> None:
    from phgs_cli.io.atomic import atomic_output

    try:
        with atomic_output(tmp, "w", overwrite=False) as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")
    except OutputError as exc:
        raise OutputError(exc.message, path) from None
