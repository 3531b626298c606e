"""The in-memory core: reduce a :class:`GaussianSet` against its source view, then refine,
fit and check it there.

:func:`compact_gaussians` is for library users who already hold a set;
:func:`phgs_cli.pipeline.compact_file` runs it for each scene file.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from phgs_cli import report as rep
from phgs_cli.errors import InvalidGaussiansError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.io.image import fit_long_side
from phgs_cli.options import CompactOptions
from phgs_cli.pipeline.output import count_within_budget
from phgs_cli.reduce.sampling import keep_count
from phgs_cli.reduce.scores import ScoreContext, select

Stage = Callable[[str], None]


def noop(_: str) -> None:
    """The stage callback that shows nothing."""


def compact_gaussians(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: CompactOptions,
    stage: Stage = noop,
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
        views: the source views' fit targets (:class:`phgs_cli.fit.FitView`, each at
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
        fits=lambda max_bytes: count_within_budget(gs, options, max_bytes),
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
        merged = merge_for_view(gs, image, camera, m, ctx, options.merge, others)
        kept, out = merged.representative, merged.gaussians
        timings["merge"] = time.perf_counter() - t
        merge_counts = (merged.passes, int((merged.parts > 1).sum()))
    else:
        kept = select(red.score, ctx, m, red.seed)
        out = gs.subset(kept)
        timings["score_and_sample"] = time.perf_counter() - t
        merge_counts = (None, None)
    layers = ctx.pixels.layer
    layer_report = rep.layer_entries(
        int(ctx.pixels.inside.sum()), _layer_counts(layers), _layer_counts(layers[kept]),
        *merge_counts,
    )  # fmt: skip
    del ctx, layers  # the per-Gaussian lookups are done with
    steps = default_refine_steps(m / n, ref.weights, red.method) if ref.steps is None else ref.steps
    extra = None
    if steps > 0 or ref.check or options.fit.fits:
        out, extra = _refine_and_check(
            gs, out, image, camera, options, steps, stage, timings, views
        )
    if options.output.sh_degree is not None:
        out = out.with_sh_degree(options.output.sh_degree)
    if options.output.drop_normals:
        out = out.without_normals()
    report = rep.reduction_report(
        method=red.method,
        score=red.score,
        seed=red.seed,
        refine_steps=steps,
        refine_steps_default=ref.steps is None,
        gaussians_before=n,
        gaussians_after=len(out),
        layers=layer_report,
        timings=timings,
        check=extra,
    )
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
    refine_report = fit_report = None
    pruned_render = out_render = fitted_dense = None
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
        reason = None
        if refined.step_kept < steps:
            reason = (
                "no step improved the source view: the reduced set is written unrefined"
                if refined.step_kept == 0
                else f"step {refined.step_kept} matched the source view best"
            )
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
        refine_report = rep.refine_entries(
            meta, refined.step_kept, refined.psnr_by_step, reason, warnings
        )
        # The refiner rendered the pruned and the refined set at the source view already;
        # clipped as render_image clips.
        pruned_render = np.clip(refined.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(refined.render.astype(np.float64), 0.0, 1.0)
        pruned = refined.gaussians
    if options.fit.fits:
        from phgs_cli.fit import FitView, fit_source_views

        stage("fit")
        t = time.perf_counter()
        targets = views or [FitView(image, camera)]
        fit = fit_source_views(pruned, targets, options.fit, eps2d, dense=gs)
        timings["fit"] = time.perf_counter() - t
        if pruned_render is None:
            pruned_render = np.clip(fit.initial_render.astype(np.float64), 0.0, 1.0)
        out_render = np.clip(fit.render.astype(np.float64), 0.0, 1.0)
        dropped = None
        if fit.antialias_dropped:
            dropped = (
                f"the {fit.antialias_tried:g} px widening ended below the reduced set at the "
                "source view, so the reduced set was fitted without it"
            )
        fit_report = rep.fit_entries(fit, dropped)
        pruned, fitted_dense = fit.gaussians, fit.dense_render
    # The check always runs here: with refinement, or because it was asked for.
    stage("check")
    t = time.perf_counter()
    if views and views[0].dense_render:
        # The source view's target is that render already (no photo there).
        dense_render = views[0].image.astype(np.float64)
    elif fitted_dense is not None:
        dense_render = fitted_dense  # made beside the fit's dense targets
    else:
        dense_render = render(gs, camera, eps2d)
    if out_render is None:
        out_render = render(pruned, camera, eps2d)
    check = rep.source_view_entries(
        psnr(dense_render, image, crop=0.0),
        psnr(out_render, image, crop=0.0),
        psnr(out_render, dense_render, crop=0.0),
        [w, h],
        None if pruned_render is None else psnr(pruned_render, image, crop=0.0),
    )
    timings["check"] = time.perf_counter() - t
    return pruned, rep.check_entries(eps2d, refine_report, fit_report, check)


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


def _layer_counts(layers: np.ndarray) -> dict[str, int]:
    labels, counts = np.unique(layers, return_counts=True)
    return {str(k): int(c) for k, c in zip(labels.tolist(), counts.tolist(), strict=True)}


def finite_or_unrefined(gs, image, camera, options, stage, out, report, views=None):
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
    warning = (
        f"refinement gave {bad} of {len(out)} Gaussians NaN or Inf parameters; "
        "wrote the unrefined (pruned) set instead"
    )
    return out, rep.unrefined_report(report, again, warning)


def check_finite_output(out: GaussianSet, ply_path) -> None:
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
