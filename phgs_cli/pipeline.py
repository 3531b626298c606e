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
from dataclasses import replace
from pathlib import Path

import numpy as np

from phgs_cli.errors import CameraError, InvalidGaussiansError, OutputError, UsageError
from phgs_cli.gaussians import GaussianSet, check_valid
from phgs_cli.io.atomic import staged
from phgs_cli.io.camera import Camera, camera_from_ply, load_camera
from phgs_cli.io.image import fit_long_side
from phgs_cli.options import METHODS, CompactOptions
from phgs_cli.reduce.sampling import budget_bytes, keep_count
from phgs_cli.reduce.scores import ScoreContext, select
from phgs_cli.views.sources import SourceArgs, check_source_args, resolve_views

# check_valid lives with GaussianSet, CompactOptions with its parts in phgs_cli.options; the
# pipeline re-exports them.
__all__ = [
    "METHODS",
    "CompactOptions",
    "Stage",
    "check_output",
    "check_valid",
    "compact_file",
    "compact_gaussians",
    "default_output",
    "default_refine_steps",
    "resolve_camera",
]


Stage = Callable[[str], None]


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


def compact_gaussians(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: CompactOptions,
    stage: Stage = _noop,
    *,
    views: list | None = None,
) -> tuple[GaussianSet, dict]:
    """Prune (and later refine) ``gs`` against its source ``image``.

    Args:
        gs: the dense Gaussians (all finite).
        image: [H, W, 3] source image in [0, 1] (or the dense render there): the merge's
            edge guidance.
        camera: the source camera at the image's size.
        options: what to keep and how.
        stage: called with each stage's name as it starts (for progress display).
        views: the source views' fit targets (:class:`phgs_cli.refine.fit.FitView`, each at
            the working size ``options.refiner.size``), the first at ``camera``; the others'
            targets guide the merge too. None: ``image`` at ``camera`` alone.

    Returns:
        The compacted set (input order preserved) and a report fragment with counts, kept
        share per layer and per-stage timings.
    """
    timings: dict[str, float] = {}
    n = len(gs)
    red, ref = options.reduce, options.refiner
    m = keep_count(
        n,
        keep=red.keep,
        count=red.count,
        max_mb=red.max_mb,
        fits=lambda max_bytes: _count_within(gs, options, max_bytes),
    )
    stage("score")
    t = time.perf_counter()
    ctx = ScoreContext(gs, camera, image)
    ctx.pixels  # noqa: B018 - computed here so its time is reported on its own
    timings["pixels"] = time.perf_counter() - t
    stage("sample")
    t = time.perf_counter()
    if red.method == "merge":
        from phgs_cli.reduce import merge_for_view

        others = [(v.image, v.camera) for v in (views or [])[1:]]
        merged = merge_for_view(gs, image, camera, m, ctx, options.merge_options(), others)
        kept, out = merged.representative, merged.gaussians
        timings["merge"] = time.perf_counter() - t
        merge_report = {
            "merge_passes": merged.passes,
            "merged_outputs": int((merged.parts > 1).sum()),
        }
    else:
        kept = select(red.score, ctx, m, red.seed)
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
    steps = default_refine_steps(m / n, ref.weights, red.method) if ref.steps is None else ref.steps
    extra: dict = {}
    if steps > 0 or ref.check or options.fit.iterations > 0:
        out, extra = _refine_and_check(
            gs, out, image, camera, options, steps, stage, timings, views
        )
    if options.output.sh_degree is not None:
        out = out.with_sh_degree(options.output.sh_degree)
    if options.output.drop_normals:
        out = out.without_normals()
    report = {
        "method": red.method,
        "score": red.score,
        "seed": red.seed,
        "refine_steps": steps,
        "refine_steps_default": ref.steps is None,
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


def _refine_and_check(gs, pruned, image, camera, options, steps, stage, timings, views=None):
    """Refine ``steps`` times and measure the source view (imports torch).

    Both work at the source view with the image downscaled to ``options.refiner.size``
    (``views``' first target, where given: the refiner works there alone, the fit at every
    view).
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
    ref = options.refiner
    eps2d = default_eps2d(gs) if ref.eps2d is None else ref.eps2d
    if views:
        image, camera = views[0].image, views[0].camera
    else:
        image = fit_long_side(image, ref.size)
        camera = camera.scaled_to(image.shape[1], image.shape[0])
    h, w = image.shape[:2]
    extra: dict = {"eps2d": eps2d}
    pruned_render = out_render = None
    if steps > 0:
        from phgs_cli.refine import load_refiner_shared, refine_gaussians

        stage("refine")
        t = time.perf_counter()
        # once a process for a batch
        model, meta = load_refiner_shared(ref.weights, options.reduce.method)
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
        # clipped as render_image clips.
        pruned_render = np.clip(refined.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(refined.render.astype(np.float64), 0.0, 1.0)
        pruned = refined.gaussians
    if options.fit.iterations > 0:
        from phgs_cli.refine.fit import FitView, fit_source_views

        stage("fit")
        t = time.perf_counter()
        targets = views or [FitView(image, camera)]
        fit = fit_source_views(pruned, targets, options.fit, eps2d, dense=gs)
        timings["fit"] = time.perf_counter() - t
        if pruned_render is None:
            pruned_render = np.clip(fit.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(fit.render.astype(np.float64), 0.0, 1.0)
        extra["fit_step_kept"] = fit.iteration_kept
        extra["fit_views"] = fit.views
        extra["antialias_px"] = fit.antialias_px
        extra["fit_unseen_shrunk"] = fit.unseen_shrunk
        if fit.source_psnr:  # several source views: each one's PSNR, unfitted and written
            extra["fit_source_views_psnr"] = [list(p) for p in fit.source_psnr]
        if fit.antialias_dropped:
            extra["antialias_dropped"] = (
                f"the {options.fit.antialias:g} px widening ended below the reduced set at the "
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

    The bundled refiner, trained at 0.25-0.75, lowers PSNR at r = 0.9 on the test scenes
    (benchmarks/results/refiner_2180_vs_2080_test30_r09_256x384.md), so a ratio more than 0.05
    above the highest trained one is flagged.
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


def _count_within(gs: GaussianSet, options: CompactOptions, max_bytes: int) -> int:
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


def _write_within(gs, image, camera, options, stage, out, report, tmp, path, fmt, views=None):
    """Write ``out`` to ``tmp``; a file over the ``--max-mb`` budget is reduced again with
    fewer Gaussians (in proportion to how far over it was) and written again.

    Returns:
        The set written (as :func:`_written`), its report and the file's bytes.

    Raises:
        UsageError: still over the budget after :data:`BUDGET_TRIES` reductions.
    """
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
        out, report = _finite_or_unrefined(gs, image, camera, fewer, stage, out, report, views)
    raise UsageError(
        f"--max-mb {red.max_mb:g}: the {fmt.name} file of {len(out):,} Gaussians is {size:,} "
        "bytes, and fewer did not fit either; allow more"
    )


def _layer_counts(layers: np.ndarray) -> dict[str, int]:
    labels, counts = np.unique(layers, return_counts=True)
    return {str(k): int(c) for k, c in zip(labels.tolist(), counts.tolist(), strict=True)}


def _finite_or_unrefined(gs, image, camera, options, stage, out, report, views=None):
    """``out`` if every value is finite, else the unrefined set at the same seed, warned.

    The input was checked finite and pruning only selects rows, so a NaN or Inf can only come
    from the refiner (extreme positions overflowing its normalisation, bad weights); no output
    ever carries one.
    """
    bad = int(out.invalid_mask().sum())
    if bad == 0 or report["refine_steps"] == 0:
        return out, report
    unrefined = replace(options, refiner=replace(options.refiner, steps=0))
    out, again = compact_gaussians(gs, image, camera, unrefined, stage, views=views)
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
        out = options.output
        return write_any(gs, tmp, fmt, spz_version=out.spz_version, ply_format=out.ply_format)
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


def _source_targets(views, gs, sources, options, stage):
    """The merge's guidance, the fit's targets and the report's words on the source views.

    Returns:
        ``(image, camera, targets, options, report)``: the first view's guidance image and its
        camera, every view's :class:`~phgs_cli.refine.fit.FitView` (None where no view could
        be derived: ``options`` then merges without a fit), and the report's entries.
    """
    ref = options.refiner
    notes = list(views.notes)
    if len(views) == 0:
        # No camera to fit at: the merge alone, its edge guidance flat (a camera that sees
        # nothing is as good as any).
        why = "; ".join(views.notes).removeprefix("no view derived: ")
        options = replace(
            options,
            fit=replace(options.fit, iterations=0),
            refiner=replace(ref, steps=0, check=False),
        )
        camera = Camera(64, 64, 32.0, 32.0, 32.0, 32.0)
        image = np.zeros((64, 64, 3), np.float32)
        report = {"camera": None, "source_target": None, "source_views": [],
                  "views_source": views.source, "view_notes": notes, "timings_s": {},
                  "warning": f"no source view ({why}): merged without a fit"}  # fmt: skip
        return image, camera, None, options, report
    from phgs_cli.raster import default_eps2d
    from phgs_cli.views.targets import prepare_targets

    if any(v.image is None for v in views):
        stage("render views")
        from phgs_cli import warmup

        warmup.wait()  # a cold cache's render kernels, compiled in the background
    eps2d = default_eps2d(gs) if ref.eps2d is None else ref.eps2d
    given = {i: str(c) for i, c in enumerate(sources.cameras)} if sources.images else {}
    prepared = prepare_targets(
        views, gs, ref.size, eps2d, options.fit.supersample,
        options.limits.max_image_megapixels, given,
    )  # fmt: skip
    if len(views) == 1 and views.source == "args" and sources.images and not sources.cameras:
        origin = "embedded"  # a lone --image on a file that embeds its camera
    elif len(views) == 1 and views.source == "args" and sources.cameras:
        origin = str(sources.cameras[0])
    else:
        origin = views[0].origin
    report = {
        "camera": origin,
        "source_target": prepared.kinds[0] if len(views) == 1 else "per view",
        "source_views": [
            {"origin": o, "target": k}
            for o, k in zip(prepared.origins, prepared.kinds, strict=True)
        ],
        "views_source": views.source,
        "view_notes": notes,
        "timings_s": {"dense_targets": prepared.seconds} if prepared.seconds else {},
    }
    return prepared.image, prepared.camera, prepared.targets, options, report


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
    stage: Stage = _noop,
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
    image, camera, targets, options, view_report = _source_targets(
        views, gs, sources, options, stage
    )
    view_timings = view_report.pop("timings_s")
    # A --max-mb budget is counted in the format written.
    options = replace(options, output=replace(wo, format=fmt.name))
    out, report = compact_gaussians(gs, image, camera, options, stage, views=targets)
    out, report = _finite_or_unrefined(gs, image, camera, options, stage, out, report, targets)
    _check_finite_output(out, ply_path)
    view_warning = view_report.pop("warning", None)  # the one line the CLI prints
    if view_report["source_target"] != "image" and "source_view" in report:
        # The first target is the dense render itself: the dense set's PSNR against it
        # measures only the anti-aliasing.
        report["source_view"].pop("psnr_dense_vs_source", None)
    stage("write")
    t = time.perf_counter()
    format_warnings = losses(out, fmt, sidecar=sidecar_path_of(out_path))
    # The .ply and the report are published together: a failure writing either leaves neither.
    with staged(out_path, overwrite=force) as tmp, _report_stage(report_path, force) as tmp_rep:
        out, report, file_bytes_after = _write_within(
            gs, image, camera, options, stage, out, report, tmp, out_path, fmt, targets
        )
        sidecar = write_sidecar(out, out_path) if needs_sidecar else None
        t_write = time.perf_counter() - t
        c_in, c_out = gs.stored_floats, out.stored_floats
        n_in = len(gs) + n_bad
        f32_before, f32_after = n_in * c_in * 4, len(out) * c_out * 4
        file_before = os.path.getsize(ply_path)
        full = {
            "input": ply_path,
            "output": str(out_path),
            "image": None
            if views.source == "none" or views[0].image is None
            else str(views[0].image),
            "camera": view_report.pop("camera"),
            "layout": gs.layout,
            **view_report,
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
            "max_file_bytes": None if red.max_mb is None else budget_bytes(red.max_mb),
            "format": fmt.name,
            "bytes_per_gaussian_after": file_bytes_after / max(len(out), 1),
            "sidecar": None if sidecar is None else str(sidecar),
            "reduction_float32": 1.0 - f32_after / f32_before,
            "reduction_file": 1.0 - file_bytes_after / file_before,
        }
        read_warnings = gs.header.warnings if gs.header is not None else []
        if view_warning:
            read_warnings = [*read_warnings, view_warning]
        if read_warnings:
            full["warnings"] = [*read_warnings, *full.get("warnings", [])]
        if format_warnings:
            full["warnings"] = full.get("warnings", []) + format_warnings
        full["timings_s"] = {
            "read": t_read,
            **view_timings,
            **report["timings_s"],
            "write": t_write,
            "total": time.perf_counter() - t0,
        }
        if tmp_rep is not None:
            _write_report(tmp_rep, full, report_path)
    return full
