"""``phgs compact``: reduce a dense Gaussian file to floor(r*N) and fit it to its source image."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.cold_cache import warming
from phgs_cli.cli.compact_report import print_report
from phgs_cli.cli.console import print_json, stages
from phgs_cli.cli.options import (
    force_option,
    json_option,
    quiet_option,
    seed_option,
)
from phgs_cli.errors import UsageError
from phgs_cli.fit import (
    DILATED_FIT_STEPS,
    DILATED_NEARBY_VIEWS,
    DILATED_SEVERAL_VIEW_STEPS,
    UNDILATED_FIT_STEPS,
    UNDILATED_NEARBY_VIEWS,
    UNDILATED_SEVERAL_VIEW_STEPS,
    FitOptions,
)
from phgs_cli.memory import return_freed_memory
from phgs_cli.options import (
    CompactOptions,
    Limits,
    OutputOptions,
    ReduceOptions,
    RefinerOptions,
)
from phgs_cli.views.sources import SourceArgs

# The defaults of every option, read from the library's option types (defined there once).
_REDUCE, _FIT, _REFINER = ReduceOptions(), FitOptions(), RefinerOptions()
_OUTPUT, _LIMITS = OutputOptions(), Limits()


def _steps_text(table) -> str:
    """A steps table's rows ``(largest ratio, steps, rate factor)`` in words (the last row's
    ratio, 1, left out)."""
    words = []
    for top, steps, scale in table:
        rate = "" if scale == 1 else f" at {scale:g}x the Adam rates"
        words.append(f"{steps}{rate}" + (f" up to r = {top:g}" if top < 1 else ""))
    return ", ".join(words[:-1] + [("then " if len(words) > 1 else "") + words[-1]])


# Help panels, in the order ``phgs compact --help`` shows them.
INPUT, REDUCTION, FIT, REFINER = "Input", "Reduction", "Fit", "Refiner"
OUTPUT, LIMITS, BATCH = "Output", "Limits", "Batch (with --manifest)"


def _needs_manifest(ctx: typer.Context, param: typer.CallbackParam, value):
    """The callback of every batch option: one given without ``--manifest`` is refused."""
    source = ctx.get_parameter_source(param.name)
    if source is not None and source.name != "DEFAULT" and ctx.params.get("manifest") is None:
        raise UsageError(f"{param.opts[0]} needs --manifest: it applies to a batch of scenes")
    return value


def compact(
    ply: Annotated[
        Path | None,
        typer.Argument(
            help="Dense Gaussian file to compact (.ply or a compressed format).",
        ),
    ] = None,
    image: Annotated[
        list[Path] | None,
        typer.Option(
            "--image",
            "-i",
            rich_help_panel=INPUT,
            help="Source image (optional: without it the fit matches the dense file's render "
            "at the source camera). Repeat with one --camera each for several source views.",
        ),
    ] = None,
    camera: Annotated[
        list[Path] | None,
        typer.Option(
            "--camera",
            "-c",
            rich_help_panel=INPUT,
            help="Camera JSON of the --image in the same place (default: the one the file "
            "embeds, else cameras derived from the Gaussians). Repeatable.",
        ),
    ] = None,
    views: Annotated[
        Path | None,
        typer.Option(
            "--views",
            rich_help_panel=INPUT,
            help='JSON list of {"image": PATH, "camera": CAM} source views (image optional).',
        ),
    ] = None,
    cameras: Annotated[
        Path | None,
        typer.Option(
            "--cameras",
            rich_help_panel=INPUT,
            help="A trained scene's cameras: INRIA cameras.json or a COLMAP text model "
            "(cameras.txt + images.txt, or their folder); at most 8, spread out.",
        ),
    ] = None,
    images_dir: Annotated[
        Path | None,
        typer.Option(
            "--images",
            rich_help_panel=INPUT,
            help="With --cameras: the folder of their photos, found by the names the cameras "
            "file gives (cameras without one fit the dense render).",
        ),
    ] = None,
    keep: Annotated[
        float | None,
        typer.Option(
            "--keep",
            "-r",
            rich_help_panel=REDUCTION,
            help="Keep ratio r in (0, 1]: keeps floor(r*N).",
        ),
    ] = None,
    count: Annotated[
        int | None,
        typer.Option("--count", rich_help_panel=REDUCTION, help="Keep exactly M Gaussians."),
    ] = None,
    max_mb: Annotated[
        float | None,
        typer.Option(
            "--max-mb",
            rich_help_panel=REDUCTION,
            help="Keep the most Gaussians whose output file, in the format written, is at "
            "most X MB (10^6 bytes).",
        ),
    ] = None,
    method: Annotated[
        str,
        typer.Option(
            "--method",
            rich_help_panel=REDUCTION,
            help="merge: each dropped Gaussian is merged into a kept neighbour (moment-matched; "
            "default); prune: the paper's importance-sampled deletion.",
        ),
    ] = _REDUCE.method,
    score: Annotated[
        str,
        typer.Option(
            "--score",
            rich_help_panel=REDUCTION,
            help="Importance criterion: im, opacity, edge, entropy, random, "
            "contribution, lightgaussian, pup.",
        ),
    ] = _REDUCE.score,
    seed: seed_option(REDUCTION) = _REDUCE.seed,
    fit_steps: Annotated[
        int | None,
        typer.Option(
            "--fit-steps",
            rich_help_panel=FIT,
            help="Adam steps on the kept Gaussians' colour, opacity and scales after the "
            "reduction, at the source view and beside it (the iterate closest to the source "
            "image is kept; 0 = none). Default: by the keep ratio, on a file with dilation "
            f"{_steps_text(DILATED_FIT_STEPS)}, without {_steps_text(UNDILATED_FIT_STEPS)}; "
            f"with several source views {_steps_text([(1.0, *DILATED_SEVERAL_VIEW_STEPS)])} "
            f"({_steps_text([(1.0, *UNDILATED_SEVERAL_VIEW_STEPS)])} without dilation). Steps "
            "given run at the default rates.",
        ),
    ] = _FIT.iterations,
    fit_views: Annotated[
        int | None,
        typer.Option(
            "--fit-views",
            rich_help_panel=FIT,
            show_default=False,
            help="Cameras beside the source where the fit matches the dense file's own "
            "render (0..6; 0 = the source view alone). Default: "
            f"{DILATED_NEARBY_VIEWS}, {UNDILATED_NEARBY_VIEWS} for a file rendered without "
            "dilation (SHARP's).",
        ),
    ] = _FIT.nearby_views,
    fit_view_scale: Annotated[
        float | None,
        typer.Option(
            "--fit-view-scale",
            rich_help_panel=FIT,
            help="Image size of the cameras beside the source, as a share of the source "
            "view's (each side; 1: the same size). Smaller fits faster. Default: 0.75 for "
            "files rendered without dilation (SHARP's), whose targets there are "
            "supersampled, else 1.",
            show_default=False,
        ),
    ] = _FIT.nearby_scale,
    antialias: Annotated[
        float | None,
        typer.Option(
            "--antialias",
            rich_help_panel=FIT,
            help="Widen every Gaussian by this many source-view pixels (standard deviation) "
            "before the fit, so novel views do not alias (0: none); dropped where the fit "
            "cannot keep the source view at the reduced set's PSNR. Default: 1 at keep "
            "ratios up to 0.25 (up to 0.5 on a dilated file), else 0.5.",
            show_default=False,
        ),
    ] = _FIT.antialias,
    footprint: Annotated[
        float,
        typer.Option(
            "--footprint",
            rich_help_panel=FIT,
            help="During the fit, pull every Gaussian's extent down by this weight: one "
            "source-view pixel of extent costs as much as this much squared error on one image "
            "sample. Keeps Gaussians as small as the image allows, so the output renders with "
            "fewer Gaussian-tile pairs (0: none).",
        ),
    ] = _FIT.footprint,
    refine_steps: Annotated[
        int | None,
        typer.Option(
            "--refine-steps",
            "-T",
            rich_help_panel=REFINER,
            help="Refinement steps (0 = prune only). Default: the weights' measured default "
            "for the keep ratio (bundled: 4 at r <= 0.5, else 0).",
        ),
    ] = None,
    weights: Annotated[
        Path | None,
        typer.Option(
            "--weights",
            rich_help_panel=REFINER,
            help="Refiner weights (default: the bundled ones).",
        ),
    ] = None,
    check: Annotated[
        bool,
        typer.Option(
            "--check/--no-check",
            rich_help_panel=REFINER,
            help="Render the source view of the dense and compacted sets and report PSNR "
            "(always on with refinement).",
        ),
    ] = _REFINER.check,
    refine_size: Annotated[
        int,
        typer.Option(
            "--refine-size",
            rich_help_panel=REFINER,
            help="Refine (and --check) at the source image downscaled to this long side in "
            "pixels; 0 = full size. The bundled refiner was trained at 384x256.",
        ),
    ] = _REFINER.size,
    eps2d: Annotated[
        float | None,
        typer.Option(
            "--eps2d",
            rich_help_panel=REFINER,
            help="Rasterizer 2D dilation (default 0 for SHARP, else 0.3).",
        ),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            rich_help_panel=OUTPUT,
            help="Output file; its extension picks the format (.ply, .compressed.ply, .spz, "
            ".sog, .splat). Default IN.compact.EXT.",
        ),
    ] = None,
    out_format: Annotated[
        str | None,
        typer.Option(
            "--format",
            rich_help_panel=OUTPUT,
            help="Output format whatever the extension: ply, compressed.ply, spz, sog, splat.",
        ),
    ] = None,
    spz_version: Annotated[
        int,
        typer.Option(
            "--spz-version",
            rich_help_panel=OUTPUT,
            help="SPZ version to write: 4 (zstd) or 3 (gzip).",
        ),
    ] = _OUTPUT.spz_version,
    ply_format: Annotated[
        str | None,
        typer.Option(
            "--ply-format",
            rich_help_panel=OUTPUT,
            help="Write .ply as binary_little_endian, binary_big_endian or ascii "
            "(default: the input's; splat-transform refuses ASCII, SHARP big-endian).",
        ),
    ] = None,
    sh_degree: Annotated[
        int | None,
        typer.Option(
            "--sh-degree", rich_help_panel=OUTPUT, help="Drop SH bands above D in the output."
        ),
    ] = None,
    drop_normals: Annotated[
        bool,
        typer.Option(
            "--drop-normals", rich_help_panel=OUTPUT, help="Leave nx, ny, nz out of the output."
        ),
    ] = _OUTPUT.drop_normals,
    report: Annotated[
        Path | None,
        typer.Option(
            "--report", rich_help_panel=OUTPUT, help="Also write the report as JSON here."
        ),
    ] = None,
    json_out: json_option(OUTPUT) = False,
    quiet: quiet_option(OUTPUT) = False,
    force: force_option(OUTPUT) = False,
    max_megapixels: Annotated[
        float,
        typer.Option(
            "--max-megapixels",
            rich_help_panel=LIMITS,
            help="Refuse source images with more pixels than this (10^6; read from the "
            "image's header before decoding).",
        ),
    ] = _LIMITS.max_image_megapixels,
    drop_invalid: Annotated[
        bool,
        typer.Option(
            "--drop-invalid",
            rich_help_panel=LIMITS,
            help="Drop Gaussians with NaN/Inf instead of refusing the file.",
        ),
    ] = _LIMITS.drop_invalid,
    manifest: Annotated[
        Path | None,
        typer.Option(
            "--manifest",
            rich_help_panel=BATCH,
            is_eager=True,  # read first, so the other batch options' callback sees it
            help="CSV or JSONL with columns ply, image, camera, output, keep: run many scenes.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            rich_help_panel=BATCH,
            callback=_needs_manifest,
            help="With --manifest: run rows on N local worker processes (Dask).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            rich_help_panel=BATCH,
            callback=_needs_manifest,
            help="With --manifest: run rows on the Dask cluster at tcp://HOST:8786.",
        ),
    ] = None,
    skip_existing: Annotated[
        bool,
        typer.Option(
            "--skip-existing",
            rich_help_panel=BATCH,
            callback=_needs_manifest,
            help="With --manifest: skip rows whose output is already a complete file of the "
            "expected count.",
        ),
    ] = False,
    results: Annotated[
        Path | None,
        typer.Option(
            "--results",
            rich_help_panel=BATCH,
            callback=_needs_manifest,
            help="With --manifest: append one JSON line per row here as rows finish.",
        ),
    ] = None,
) -> int:
    """Reduce IN to floor(r*N) Gaussians by image-guided merging, fit them to the source views
    (a photo, or the dense file's render there), and write .ply in the input's layout or a
    compressed format chosen by the extension.

    Example: phgs compact scene.ply --image src.png --camera cam.json --keep 0.25 -o scene.sog
    """
    from phgs_cli.pipeline import compact_file, default_refine_steps

    planned = refine_steps
    if planned is None and keep is not None and manifest is None:
        planned = default_refine_steps(keep, weights, method)
    if planned == 0 and not check and fit_steps == 0:
        # Pruning only: numpy-sized temporaries, where peak memory is the figure that counts.
        # torch's allocations would pay page faults for every returned block.
        return_freed_memory()

    opts = CompactOptions(
        reduce=ReduceOptions(
            keep=keep, count=count, max_mb=max_mb, method=method, score=score, seed=seed
        ),
        fit=FitOptions(
            iterations=fit_steps,
            nearby_views=fit_views,
            nearby_scale=fit_view_scale,
            antialias=antialias,
            footprint=footprint,
        ),
        refiner=RefinerOptions(
            steps=refine_steps,
            weights=None if weights is None else str(weights),
            size=refine_size,
            eps2d=eps2d,
            check=check,
        ),
        output=OutputOptions(
            format=out_format,
            spz_version=spz_version,
            ply_format=ply_format,
            sh_degree=sh_degree,
            drop_normals=drop_normals,
        ),
        limits=Limits(max_image_megapixels=max_megapixels, drop_invalid=drop_invalid),
    )
    if manifest is None:
        if ply is None:
            raise UsageError("give IN.ply (or --manifest FILE)")
        if keep is None and count is None and max_mb is None:
            raise UsageError("give one of --keep R, --count M or --max-mb X")
        sources = SourceArgs(
            images=tuple(image or ()), cameras=tuple(camera or ()), views=views,
            camera_set=cameras, images_dir=images_dir,
        )  # fmt: skip
        refines = planned is None or planned > 0
        # read, score, sample, write; + refine and check; + fit (and check)
        fits = opts.fit.fits
        n_stages = (6 if refines else 4 + (check or fits)) + fits
        with stages(not (quiet or json_out), n_stages, "compact") as stage:
            rep = compact_file(
                ply, None, opts, sources=sources, output=output, force=force,
                report_path=report, stage=warming(stage, opts, quiet),
            )  # fmt: skip
        if json_out:
            print_json(rep)
        elif not quiet:
            print_report(rep)
        if not quiet:
            for w in rep.get("warnings", []):
                sys.stderr.write(f"phgs: warning: {w}\n")  # one line, never wrapped
        return 0

    if ply is not None or image or camera or views or cameras or images_dir:
        raise UsageError(
            "--manifest runs the scenes it lists; give no IN.ply or source views with it"
        )
    from phgs_cli.cli.batch import run_manifest

    doc, code = run_manifest(
        manifest,
        opts,
        workers=workers,
        scheduler=scheduler,
        skip_existing=skip_existing,
        results=results,
        force=force,
        quiet=quiet,
        json_out=json_out,
        report=report,
    )
    if report is not None:
        _write_json(report, doc, force)
    return code


def _write_json(path: Path, doc: dict, force: bool) -> None:
    from phgs_cli.io.atomic import atomic_output

    with atomic_output(path, "w", overwrite=force) as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
