"""The compaction pipeline: read, score, sample, (refine), write, report.

:func:`compact_file` is what ``phgs compact`` runs for each scene; :func:`compact_gaussians`
is the in-memory core for library users who already hold a :class:`GaussianSet`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError, InvalidGaussiansError, OutputError, UsageError
from phgs_cli.gaussians import GaussianSet, check_valid
from phgs_cli.io.atomic import staged
from phgs_cli.io.camera import Camera, camera_from_ply, load_camera
from phgs_cli.io.image import (
    DEFAULT_MAX_MEGAPIXELS,
    WORK_MAX_SIDE,
    fit_long_side,
    load_image,
)
from phgs_cli.reduce.sampling import keep_count
from phgs_cli.reduce.scores import ScoreContext, score_names, select
from phgs_cli.refine.antialias import DEFAULT_ANTIALIAS_PX
from phgs_cli.refine.fit import DEFAULT_FOOTPRINT_WEIGHT, MAX_ANTIALIAS_PX, MAX_NEARBY_VIEWS

# check_valid lives with GaussianSet; the pipeline re-exports it as one of its stages.
__all__ = [
    "METHODS",
    "CompactOptions",
    "Stage",
    "check_options",
    "check_output",
    "check_valid",
    "compact_file",
    "compact_gaussians",
    "default_output",
    "default_refine_steps",
    "resolve_camera",
]


@dataclass
class CompactOptions:
    """How to compact. Exactly one of ``keep``, ``count``, ``max_mb`` is set."""

    keep: float | None = None
    count: int | None = None
    max_mb: float | None = None
    method: str = "merge"  # "merge" (neighbours merged into kept ones) or "prune" (the paper's)
    score: str = "im"  # the prune method's sampling criterion
    seed: int = 0
    refine_steps: int | None = None  # None: the weights' default for the keep ratio
    # Adam steps on colour, opacity and scales after the reduction, at the source view and at
    # ``fit_views`` cameras beside it whose targets are the dense set's renders
    # (phgs_cli.refine.fit says why both).
    fit_steps: int = 20
    fit_views: int = 4
    # Widening of every Gaussian before the fit, in source-view pixels (phgs_cli.refine.
    # antialias); 0: none.
    antialias: float = DEFAULT_ANTIALIAS_PX
    # The fit's pull on every Gaussian's extent (phgs_cli.refine.fit's footprint term); 0: none.
    footprint: float = DEFAULT_FOOTPRINT_WEIGHT
    sh_degree: int | None = None
    drop_normals: bool = False
    drop_invalid: bool = False
    weights: str | None = None  # refiner weights (default: the bundled ones)
    check: bool = False  # render the source view of dense and compacted sets (imports torch)
    eps2d: float | None = None  # rasterizer dilation (default: 0 for SHARP files, else 0.3)
    # Refinement and the check work at the source image downscaled to this long side: the
    # bundled refiner was trained at 384x256, and its time and memory grow with the pixels
    # (a SHARP-size file with a 1536x1024 image: 18.5 s and 3.3 GB at full size, 6 s and
    # 1.0 GB at 512). None or 0: full size.
    refine_size: int | None = 512
    max_image_megapixels: float = DEFAULT_MAX_MEGAPIXELS  # checked from the image's header
    # Output file format (phgs_cli.io.formats name); None: from the output's extension.
    out_format: str | None = None
    spz_version: int = 4
    ply_format: str | None = None  # "binary_little_endian" etc.; None: the input's


Stage = Callable[[str], None]
METHODS = ("merge", "prune")


def _noop(_: str) -> None:
    pass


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


def resolve_camera(
    gs: GaussianSet, camera_path: str | Path | None, image: np.ndarray, ply_path: str
) -> tuple[Camera, str]:
    """The source camera at the image's size, and where it came from.

    Raises:
        CameraError: no camera, a bad one, or an aspect ratio that differs from the image's.
    """
    if camera_path is not None:
        cam, origin = load_camera(camera_path), str(camera_path)
        where = str(camera_path)
    else:
        cam = camera_from_ply(gs.header, ply_path) if gs.header is not None else None
        if cam is None:
            raise CameraError("the file embeds no camera: pass --camera CAM.json", ply_path)
        origin, where = "embedded", ply_path
    h, w = image.shape[:2]
    return cam.scaled_to(w, h, where), origin


def check_options(options: CompactOptions) -> None:
    """Refuse options that no input can make valid.

    Raises:
        UsageError: an unknown method or score, negative steps, a refine size below 16
            pixels or an SH degree outside 0..3.
    """
    if options.method not in METHODS:
        raise UsageError(f"unknown method {options.method!r}; choose from {', '.join(METHODS)}")
    if options.score not in score_names():
        raise UsageError(f"unknown score {options.score!r}; choose from {', '.join(score_names())}")
    if options.refine_steps is not None and options.refine_steps < 0:
        raise UsageError("--refine-steps must be >= 0")
    if not 0 <= options.fit_steps <= 10_000:
        raise UsageError(f"--fit-steps must be 0..10000, got {options.fit_steps}")
    if not 0 <= options.fit_views <= MAX_NEARBY_VIEWS:
        raise UsageError(f"--fit-views must be 0..{MAX_NEARBY_VIEWS}, got {options.fit_views}")
    if not (math.isfinite(options.antialias) and 0 <= options.antialias <= MAX_ANTIALIAS_PX):
        raise UsageError(f"--antialias must be 0..{MAX_ANTIALIAS_PX:g} px, got {options.antialias}")
    if not (math.isfinite(options.footprint) and options.footprint >= 0):
        raise UsageError(f"--footprint must be a number >= 0, got {options.footprint}")
    if options.refine_size is not None and 0 < options.refine_size < 16:
        raise UsageError(
            f"--refine-size must be 0 (full size) or at least 16 pixels, got {options.refine_size}"
        )
    if options.sh_degree is not None and options.sh_degree not in (0, 1, 2, 3):
        raise UsageError(f"--sh-degree must be 0, 1, 2 or 3, got {options.sh_degree}")


def compact_gaussians(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: CompactOptions,
    stage: Stage = _noop,
) -> tuple[GaussianSet, dict]:
    """Prune (and later refine) ``gs`` against its source ``image``.

    Args:
        gs: the dense Gaussians (all finite).
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        options: what to keep and how.
        stage: called with each stage's name as it starts (for progress display).

    Returns:
        The compacted set (input order preserved) and a report fragment with counts, kept
        share per layer and per-stage timings.
    """
    check_options(options)
    timings: dict[str, float] = {}
    n = len(gs)
    m = keep_count(
        n,
        keep=options.keep,
        count=options.count,
        max_mb=options.max_mb,
        floats_per_gaussian=_out_floats(gs, options),
    )
    stage("score")
    t = time.perf_counter()
    ctx = ScoreContext(gs, camera, image)
    ctx.pixels  # noqa: B018 - computed here so its time is reported on its own
    timings["pixels"] = time.perf_counter() - t
    stage("sample")
    t = time.perf_counter()
    if options.method == "merge":
        from phgs_cli.reduce import merge_for_view

        merged = merge_for_view(gs, image, camera, m, ctx)
        kept, out = merged.representative, merged.gaussians
        timings["merge"] = time.perf_counter() - t
        merge_report = {
            "merge_passes": merged.passes,
            "merged_outputs": int((merged.parts > 1).sum()),
        }
    else:
        kept = select(options.score, ctx, m, options.seed)
        out = gs.subset(kept)
        timings["score_and_sample"] = time.perf_counter() - t
        merge_report = {}
    layers = ctx.pixels.layer
    layer_report = {
        "inside_image": int(ctx.pixels.inside.sum()),
        "layers_before": _layer_counts(layers),
        "layers_after": _layer_counts(layers[kept]),
        **merge_report,
    }
    del ctx, layers  # the per-Gaussian lookups are done with
    steps = (
        default_refine_steps(m / n, options.weights, options.method)
        if options.refine_steps is None
        else options.refine_steps
    )
    extra: dict = {}
    if steps > 0 or options.check or options.fit_steps > 0:
        out, extra = _refine_and_check(gs, out, image, camera, options, steps, stage, timings)
    if options.sh_degree is not None:
        out = out.with_sh_degree(options.sh_degree)
    if options.drop_normals:
        out = out.without_normals()
    report = {
        "method": options.method,
        "score": options.score,
        "seed": options.seed,
        "refine_steps": steps,
        "refine_steps_default": options.refine_steps is None,
        "gaussians_before": n,
        "gaussians_after": len(out),
        "keep_ratio": len(out) / n,
        **layer_report,
        "timings_s": timings,
        **extra,
    }
    return out, report


def default_refine_steps(
    ratio: float, weights: str | Path | None = None, method: str = "merge"
) -> int:
    """T when none is asked: the weights' ``default_refine_steps`` at this keep ratio.

    0 (reduce only) where refining measured no better than reducing alone, for weights that
    record no default, for weights trained on another reduction than ``method`` (their
    metadata's ``reduction``, ``prune`` when absent: the bundled refiner learned to repair
    pruned sets and makes merged ones worse), and when no weights are given and none are
    bundled. Reads only the file's metadata (no torch).

    Raises:
        WeightsError: ``weights`` names a file that is missing or not safetensors.
    """
    from phgs_cli.refine.weights import (
        WeightsError,
        default_steps_for,
        read_metadata,
        resolve_weights_path,
    )

    try:
        path = resolve_weights_path(weights, method)
    except WeightsError:
        if weights is not None:
            raise
        return 0
    meta = read_metadata(path)
    if meta.get("reduction", "prune") != method:
        return 0
    return default_steps_for(ratio, meta, path)


def _refine_and_check(gs, pruned, image, camera, options, steps, stage, timings):
    """Refine ``steps`` times and measure the source view (imports torch).

    Both work at the source view with the image downscaled to ``options.refine_size``.
    """
    from phgs_cli import warmup

    waited = warmup.wait()  # a cold cache's rasterizer kernels, compiled beside the merge
    if waited:
        timings["compile_wait"] = waited
    t = time.perf_counter()
    from phgs_cli.evaluate.metrics import psnr
    from phgs_cli.raster import default_eps2d
    from phgs_cli.raster.numpy_api import render_image as render

    if steps > 0:
        import phgs_cli.refine.refine  # noqa: F401 - torch, timed on its own
    import phgs_cli.raster.numpy_api  # noqa: F401 - the compiled kernels

    timings["import_torch_and_kernels" if steps > 0 else "import_kernels"] = time.perf_counter() - t
    eps2d = default_eps2d(gs) if options.eps2d is None else options.eps2d
    image = fit_long_side(image, options.refine_size)
    h, w = image.shape[:2]
    camera = camera.scaled_to(w, h)
    extra: dict = {"eps2d": eps2d}
    pruned_render = out_render = None
    if steps > 0:
        from phgs_cli.refine import load_refiner_shared, refine_gaussians

        stage("refine")
        t = time.perf_counter()
        # once a process for a batch
        model, meta = load_refiner_shared(options.weights, options.method)
        timings["load_refiner"] = time.perf_counter() - t
        t = time.perf_counter()
        refined = refine_gaussians(pruned, image, camera, model, steps, eps2d)
        timings["refine"] = time.perf_counter() - t
        extra["refiner"] = {
            k: meta.get(k) for k in ("architecture", "format_version", "train_steps")
        }
        extra["refine_step_kept"] = refined.step_kept
        extra["refine_psnr_by_step"] = refined.psnr_by_step
        if refined.step_kept < steps:
            reason = (
                "no step improved the source view: the reduced set is written unrefined"
                if refined.step_kept == 0
                else f"step {refined.step_kept} matched the source view best"
            )
            extra["refine_note"] = reason
        warnings = []
        bad = [t for t, p in enumerate(refined.psnr_by_step) if p == float("-inf")]
        if bad:
            word = "step" if len(bad) == 1 else "steps"
            warnings.append(
                f"refinement gave NaN or Inf parameters at {word} "
                f"{', '.join(map(str, bad))}: they were not kept"
            )
        warning = _outside_trained_ratios(len(pruned) / len(gs), meta)
        if warning:
            warnings.append(warning)
        if warnings:
            extra["warnings"] = warnings
        # The refiner rendered the pruned and the refined set at the source view already;
        # clipped as evaluate.render clips.
        pruned_render = np.clip(refined.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(refined.render.astype(np.float64), 0.0, 1.0)
        pruned = refined.gaussians
    if options.fit_steps > 0:
        from phgs_cli.refine.fit import FitOptions, fit_source_view

        stage("fit")
        t = time.perf_counter()
        fit_options = FitOptions(
            options.fit_steps,
            nearby_views=options.fit_views,
            antialias=options.antialias,
            footprint=options.footprint,
        )
        fit = fit_source_view(pruned, image, camera, fit_options, eps2d, dense=gs)
        timings["fit"] = time.perf_counter() - t
        if pruned_render is None:
            pruned_render = np.clip(fit.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(fit.render.astype(np.float64), 0.0, 1.0)
        extra["fit_step_kept"] = fit.iteration_kept
        extra["fit_views"] = fit.views
        extra["antialias_px"] = fit.antialias_px
        extra["fit_unseen_shrunk"] = fit.unseen_shrunk
        if fit.antialias_dropped:
            extra["antialias_dropped"] = (
                f"the {options.antialias:g} px widening ended below the reduced set at the "
                "source view, so the reduced set was fitted without it"
            )
        pruned = fit.gaussians
    # The check always runs here: with refinement, or because it was asked for.
    stage("check")
    t = time.perf_counter()
    dense_render = render(gs, camera, eps2d)
    if out_render is None:
        out_render = render(pruned, camera, eps2d)
    check = {
        "psnr_dense_vs_source": psnr(dense_render, image, crop=0.0),
        "psnr_output_vs_source": psnr(out_render, image, crop=0.0),
        "psnr_output_vs_dense": psnr(out_render, dense_render, crop=0.0),
        "view_size": [w, h],  # where refinement and these renders ran
    }
    if pruned_render is not None:
        check["psnr_pruned_vs_source"] = psnr(pruned_render, image, crop=0.0)
    extra["source_view"] = check
    timings["check"] = time.perf_counter() - t
    return pruned, extra


def _outside_trained_ratios(ratio: float, meta: dict[str, str]) -> str | None:
    """A warning when refining above the keep ratios the weights were trained at.

    The bundled refiner, trained at 0.25-0.75, lowers PSNR at r = 0.9 (-0.14 dB at T=4 on the
    test scenes), so a ratio more than 0.05 above the highest trained one is flagged.
    """
    try:
        trained = [float(r) for r in json.loads(meta.get("keep_ratios", "[]"))]
    except (TypeError, ValueError):
        return None
    if not trained or ratio <= max(trained) + 0.05:
        return None
    return (
        f"keep ratio {ratio:.2f} is above the ratios the refiner was trained at "
        f"({min(trained):g}-{max(trained):g}): refinement may lower quality there "
        "(-T 0 prunes only)"
    )


def _out_floats(gs: GaussianSet, options: CompactOptions) -> int:
    if options.sh_degree is None:
        return gs.stored_floats
    return gs.with_sh_degree(options.sh_degree).stored_floats


def _layer_counts(layers: np.ndarray) -> dict[str, int]:
    labels, counts = np.unique(layers, return_counts=True)
    return {str(k): int(c) for k, c in zip(labels.tolist(), counts.tolist(), strict=True)}


def _finite_or_unrefined(gs, image, camera, options, stage, out, report):
    """``out`` if every value is finite, else the unrefined set at the same seed, warned.

    The input was checked finite and pruning only selects rows, so a NaN or Inf can only come
    from the refiner (extreme positions overflowing its normalisation, bad weights); no output
    ever carries one.
    """
    from dataclasses import replace

    bad = int(out.invalid_mask().sum())
    if bad == 0 or report["refine_steps"] == 0:
        return out, report
    out, again = compact_gaussians(gs, image, camera, replace(options, refine_steps=0), stage)
    again["refine_steps_default"] = report["refine_steps_default"]
    warning = (
        f"refinement gave {bad} of {len(out)} Gaussians NaN or Inf parameters; "
        "wrote the unrefined (pruned) set instead"
    )
    again["warnings"] = [*report.get("warnings", []), warning]
    return out, again


def _check_finite_output(out: GaussianSet, ply_path) -> None:
    """Refuse to write a set that phgs's own reader would refuse (NaN, Inf, an overflowing
    scale): the input was checked, so this is the last guard, with nothing written."""
    bad = out.invalid_mask()
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        names = [k for k, v in out.param_arrays().items() if not np.isfinite(v[first]).all()]
        raise InvalidGaussiansError(
            f"compaction gave {int(bad.sum())} of {len(out)} Gaussians NaN, Inf or overflowing "
            f"parameters (first: output row {first}, {', '.join(names) or 'log_scales'}); "
            "nothing was written",
            ply_path,
        )


def _write_out(gs: GaussianSet, tmp: Path, path: Path, fmt, options: CompactOptions) -> int:
    """Write ``gs`` in ``fmt`` to the temporary ``tmp``; errors name the output ``path``."""
    from phgs_cli.io.formats import write_any

    try:
        return write_any(
            gs, tmp, fmt, spz_version=options.spz_version, ply_format=options.ply_format
        )
    except OutputError as exc:  # it names the temporary file
        raise OutputError(exc.message, path) from None


def _report_stage(path: str | Path | None, force: bool):
    """A temporary path for the report (published on success), or None without one."""
    import contextlib

    return contextlib.nullcontext() if path is None else staged(path, overwrite=force)


def _write_report(tmp: Path, doc: dict, path: str | Path) -> None:
    from phgs_cli.io.atomic import atomic_output

    try:
        with atomic_output(tmp, "w", overwrite=False) as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")
    except OutputError as exc:
        raise OutputError(exc.message, path) from None


def compact_file(
    ply_path: str | Path,
    image_path: str | Path,
    options: CompactOptions,
    *,
    camera_path: str | Path | None = None,
    output: str | Path | None = None,
    force: bool = False,
    report_path: str | Path | None = None,
    stage: Stage = _noop,
) -> dict:
    """Compact one .ply file and write the result; return the storage report.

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
    out_path = check_output(
        ply_path,
        output or default_output(ply_path),
        force,
        inputs=(image_path, camera_path, options.weights),
        report=report_path,
    )
    # An extension phgs cannot write is refused before any work, as is a bad --format.
    fmt = format_for_output(out_path, options.out_format)
    check_write_options(fmt, spz_version=options.spz_version, ply_format=options.ply_format)
    check_options(options)
    # Ratio errors are usage errors: report them before reading a large file.
    keep_count(10**9, keep=options.keep, count=options.count, max_mb=options.max_mb)
    if not (options.max_image_megapixels > 0):  # NaN too
        raise UsageError(
            f"--max-megapixels must be a positive number, got {options.max_image_megapixels}"
        )
    if options.weights is not None:
        # A pickle, a broken file or absurd sizes: refused before the work, from the header.
        from phgs_cli.refine.weights import check_weights, read_metadata

        if options.refine_steps == 0:
            read_metadata(options.weights)
        else:
            check_weights(options.weights)
    stage("read")
    t = time.perf_counter()
    gs = read_any(ply_path)
    if options.sh_degree is not None and options.sh_degree > gs.sh_degree:
        raise UsageError(
            f"--sh-degree {options.sh_degree} keeps more bands than the input has "
            f"(SH degree {gs.sh_degree}); phgs never adds bands"
        )
    needs_sidecar = fmt.name != "ply" and sidecar_document(gs) is not None
    if needs_sidecar:
        check_sidecar(out_path, force)
    # Beyond the working size nothing uses the pixels (the fit works on a smaller copy):
    # reduced while decoded, unless the fit is asked to work at full size.
    work = None if options.refine_size == 0 else max(WORK_MAX_SIDE, options.refine_size or 0)
    image = load_image(image_path, options.max_image_megapixels, max_side=work)
    camera, origin = resolve_camera(gs, camera_path, image, ply_path)
    gs, n_bad = check_valid(gs, ply_path, options.drop_invalid)
    t_read = time.perf_counter() - t
    out, report = compact_gaussians(gs, image, camera, options, stage)
    out, report = _finite_or_unrefined(gs, image, camera, options, stage, out, report)
    _check_finite_output(out, ply_path)
    stage("write")
    t = time.perf_counter()
    if out.layout == "sharp":
        from phgs_cli.io.ply.sharp import with_sharp_disparity

        out = with_sharp_disparity(out)  # SHARP's writer derives it from the set it writes
    format_warnings = losses(out, fmt, sidecar=sidecar_path_of(out_path))
    if out.sh_degree > fmt.max_sh_degree:
        out = out.with_sh_degree(fmt.max_sh_degree)  # so C and sh_degree report what is stored
    # The .ply and the report are published together: a failure writing either leaves neither.
    with staged(out_path, overwrite=force) as tmp, _report_stage(report_path, force) as tmp_rep:
        file_bytes_after = _write_out(out, tmp, out_path, fmt, options)
        sidecar = write_sidecar(out, out_path) if needs_sidecar else None
        t_write = time.perf_counter() - t
        c_in, c_out = gs.stored_floats, out.stored_floats
        n_in = len(gs) + n_bad
        f32_before, f32_after = n_in * c_in * 4, len(out) * c_out * 4
        file_before = os.path.getsize(ply_path)
        full = {
            "input": ply_path,
            "output": str(out_path),
            "image": str(image_path),
            "camera": origin,
            "layout": gs.layout,
            "sh_degree": out.sh_degree,
            "dropped_invalid": n_bad,
            **report,
            "gaussians_before": n_in,
            "floats_per_gaussian_before": c_in,
            "floats_per_gaussian_after": c_out,
            "float32_bytes_before": f32_before,
            "float32_bytes_after": f32_after,
            "file_bytes_before": file_before,
            "file_bytes_after": file_bytes_after,
            "format": fmt.name,
            "bytes_per_gaussian_after": file_bytes_after / max(len(out), 1),
            "sidecar": None if sidecar is None else str(sidecar),
            "reduction_float32": 1.0 - f32_after / f32_before,
            "reduction_file": 1.0 - file_bytes_after / file_before,
        }
        read_warnings = gs.header.warnings if gs.header is not None else []
        if read_warnings:
            full["warnings"] = [*read_warnings, *full.get("warnings", [])]
        if format_warnings:
            full["warnings"] = full.get("warnings", []) + format_warnings
        full["timings_s"] = {
            "read": t_read,
            **report["timings_s"],
            "write": t_write,
            "total": time.perf_counter() - t0,
        }
        if tmp_rep is not None:
            _write_report(tmp_rep, full, report_path)
    return full
