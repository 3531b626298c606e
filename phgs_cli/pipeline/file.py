"""One scene file compacted: read, resolve its source views, reduce, write, report."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

from phgs_cli import report as rep
from phgs_cli.errors import UsageError
from phgs_cli.gaussians import check_valid
from phgs_cli.io.atomic import staged
from phgs_cli.options import CompactOptions
from phgs_cli.pipeline.core import (
    Stage,
    check_finite_output,
    compact_gaussians,
    finite_or_unrefined,
    noop,
)
from phgs_cli.pipeline.output import (
    check_output,
    default_output,
    report_stage,
    write_report,
    write_within,
)
from phgs_cli.pipeline.sources import source_targets
from phgs_cli.reduce.sampling import budget_bytes, keep_count
from phgs_cli.views.sources import SourceArgs, check_source_args, resolve_views


def compact_file(
    ply_path: str | Path,
    image_path: str | Path | None,
    options: CompactOptions,
    *,
    camera_path: str | Path | None = None,
    sources: SourceArgs | None = None,
    output: str | Path | None = None,
    force: bool = False,
    report_path: str | Path | None = None,
    stage: Stage = noop,
) -> dict:
    """Compact one .ply file and write the result; return the storage report.

    The source views come from ``image_path`` and ``camera_path``, or from ``sources`` (several
    images and cameras, a views file, a trained scene's cameras); with neither, from the camera
    the file embeds or cameras derived from the Gaussians (:mod:`phgs_cli.views.sources`). A
    view without photo is fitted to the dense file's render there; where no view can be
    derived the set is merged without a fit, and the report's ``notes`` say so.

    The output and ``report_path`` (the returned report as JSON) are checked before any work
    against the inputs and each other, written to temporary files and published together,
    without replacing an existing file unless ``force``. The input is only read.

    Raises:
        PhgsError: bad input (file, image, camera, parameters) or output.
    """
    from phgs_cli.io.formats import check_write_options, format_for_output, losses, read_any
    from phgs_cli.io.formats.sidecar import check_sidecar, sidecar_document, write_sidecar
    from phgs_cli.io.formats.sidecar import sidecar_path as sidecar_path_of

    t0 = time.perf_counter()
    ply_path = str(ply_path)
    red, ref, wo = options.reduce, options.refiner, options.output
    if sources is None:
        sources = SourceArgs.of(image_path, camera_path)
    elif image_path is not None or camera_path is not None:
        raise UsageError("give the source views as image_path / camera_path or sources, not both")
    check_source_args(sources)
    out_path = check_output(
        ply_path,
        output or default_output(ply_path),
        force,
        inputs=(*sources.files, ref.weights),
        report=report_path,
    )
    # An extension phgs cannot write is refused before any work, as is a bad --format.
    fmt = format_for_output(out_path, wo.format)
    check_write_options(fmt, spz_version=wo.spz_version, ply_format=wo.ply_format)
    # Ratio errors are usage errors: report them before reading a large file.
    keep_count(10**9, keep=red.keep, count=red.count, max_mb=red.max_mb)
    if ref.weights is not None:
        # A pickle, a broken file or absurd sizes: refused before the work, from the header.
        from phgs_cli.refine.weights import check_weights, read_metadata

        if ref.steps == 0:
            read_metadata(ref.weights)
        else:
            check_weights(ref.weights)
    stage("read")
    t = time.perf_counter()
    gs = read_any(ply_path)
    if wo.sh_degree is not None and wo.sh_degree > gs.sh_degree:
        raise UsageError(
            f"--sh-degree {wo.sh_degree} keeps more bands than the input has "
            f"(SH degree {gs.sh_degree}); phgs never adds bands"
        )
    needs_sidecar = fmt.name != "ply" and sidecar_document(gs) is not None
    if needs_sidecar:
        check_sidecar(out_path, force)
    views = resolve_views(sources, gs, ply_path)
    gs, n_bad = check_valid(gs, ply_path, options.limits.drop_invalid)
    t_read = time.perf_counter() - t
    image, camera, targets, options, view_report = source_targets(
        views, gs, sources, options, stage
    )
    view_timings = view_report.pop("timings_s")
    # A --max-mb budget is counted in the format written.
    options = replace(options, output=replace(wo, format=fmt.name))
    out, report = compact_gaussians(gs, image, camera, options, stage, views=targets)
    out, report = finite_or_unrefined(gs, image, camera, options, stage, out, report, targets)
    check_finite_output(out, ply_path)
    view_warning = view_report.pop("warning", None)  # the one line the CLI prints
    if view_report["source_target"] != "image":
        rep.drop_dense_psnr(report)  # the first target is the dense render itself
    stage("write")
    t = time.perf_counter()
    format_warnings = losses(out, fmt, sidecar=sidecar_path_of(out_path))
    # The .ply and the report are published together: a failure writing either leaves neither.
    with staged(out_path, overwrite=force) as tmp, report_stage(report_path, force) as tmp_rep:
        out, report, file_bytes_after = write_within(
            gs, image, camera, options, stage, out, report, tmp, out_path, fmt, targets
        )
        sidecar = write_sidecar(out, out_path) if needs_sidecar else None
        t_write = time.perf_counter() - t
        read_warnings = gs.header.warnings if gs.header is not None else []
        if view_warning:
            read_warnings = [*read_warnings, view_warning]
        full = rep.file_report(
            input_path=ply_path,
            output_path=str(out_path),
            image=None if views.source == "none" or views[0].image is None else str(views[0].image),
            layout=gs.layout,
            views=view_report,
            sh_degree=out.sh_degree,
            dropped_invalid=n_bad,
            reduction=report,
            gaussians_before=len(gs) + n_bad,
            floats_before=gs.stored_floats,
            floats_after=out.stored_floats,
            gaussians_after=len(out),
            file_bytes_before=os.path.getsize(ply_path),
            file_bytes_after=file_bytes_after,
            max_file_bytes=None if red.max_mb is None else budget_bytes(red.max_mb),
            format_name=fmt.name,
            sidecar=None if sidecar is None else str(sidecar),
            warnings=read_warnings,
            format_warnings=format_warnings,
            timings={
                "read": t_read,
                **view_timings,
                **report["timings_s"],
                "write": t_write,
                "total": time.perf_counter() - t0,
            },
        )
        if tmp_rep is not None:
            write_report(tmp_rep, full, report_path)
    return full
