"""The compaction report: every key of what ``phgs compact --report`` writes is named here.

:func:`phgs_cli.pipeline.compact_gaussians` returns :func:`reduction_report` (with
:func:`check_entries` where it refined, fitted or checked the source view);
:func:`phgs_cli.pipeline.compact_file` returns :func:`file_report`, which wraps it with the
files, the source views (:func:`view_entries`, :func:`no_view_entries`) and the storage
figures. The reports stay plain dicts, in this key order: the CLI, batch result rows, tests
and benchmarks read them as JSON.
"""

from __future__ import annotations

from typing import Any

Report = dict[str, Any]

__all__ = [
    "Report",
    "check_entries",
    "file_report",
    "fit_entries",
    "layer_entries",
    "no_view_entries",
    "reduction_report",
    "refine_entries",
    "source_view_entries",
    "unrefined_report",
    "view_entries",
]


def layer_entries(
    inside_image: int,
    layers_before: dict[str, int],
    layers_after: dict[str, int],
    merge_passes: int | None = None,
    merged_outputs: int | None = None,
) -> Report:
    """How many Gaussians the source view sees and the count per layer, before and after
    (with the merge's passes and how many outputs merged several inputs, for ``merge``)."""
    doc: Report = {
        "inside_image": inside_image,
        "layers_before": layers_before,
        "layers_after": layers_after,
    }
    if merge_passes is not None:
        doc["merge_passes"] = merge_passes
        doc["merged_outputs"] = merged_outputs
    return doc


def refine_entries(
    meta: dict, step_kept: int, psnr_by_step: list[float], note: str | None, warnings: list[str]
) -> Report:
    """The learned refiner's part: which weights, the step kept and each step's PSNR."""
    doc: Report = {
        "refiner": {k: meta.get(k) for k in ("architecture", "format_version", "train_steps")},
        "refine_step_kept": step_kept,
        "refine_psnr_by_step": psnr_by_step,
    }
    if note is not None:
        doc["refine_note"] = note
    if warnings:
        doc["warnings"] = warnings
    return doc


def fit_entries(fit, antialias_dropped: str | None) -> Report:
    """The fit's part, from its :class:`phgs_cli.fit.FitResult` (``antialias_dropped``: the
    note for a widening asked for and not kept)."""
    doc: Report = {
        "fit_steps": fit.steps,
        "fit_rates": dict(fit.rates),
        "fit_step_kept": fit.iteration_kept,
        "fit_views": fit.views,
        "antialias_px": fit.antialias_px,
        "fit_unseen_shrunk": fit.unseen_shrunk,
    }
    if fit.nearby_size is not None:  # the views beside the source: [width, height]
        doc["fit_view_size"] = list(fit.nearby_size)
    if fit.source_psnr:  # several source views: each one's PSNR, unfitted and written
        doc["fit_source_views_psnr"] = [list(p) for p in fit.source_psnr]
    if antialias_dropped is not None:
        doc["antialias_dropped"] = antialias_dropped
    return doc


def source_view_entries(
    dense_vs_source: float,
    output_vs_source: float,
    output_vs_dense: float,
    view_size: list[int],
    pruned_vs_source: float | None,
) -> Report:
    """The check at the source view: PSNRs of the dense, written and reduced sets."""
    doc: Report = {
        "psnr_dense_vs_source": dense_vs_source,
        "psnr_output_vs_source": output_vs_source,
        "psnr_output_vs_dense": output_vs_dense,
        "view_size": view_size,  # where refinement and these renders ran
    }
    if pruned_vs_source is not None:
        doc["psnr_pruned_vs_source"] = pruned_vs_source
    return doc


def check_entries(
    eps2d: float, refine: Report | None, fit: Report | None, source_view: Report
) -> Report:
    """What refining, fitting and checking the source view add to the reduction's report."""
    return {"eps2d": eps2d, **(refine or {}), **(fit or {}), "source_view": source_view}


def reduction_report(
    *,
    method: str,
    score: str,
    seed: int,
    refine_steps: int,
    refine_steps_default: bool,
    gaussians_before: int,
    gaussians_after: int,
    layers: Report,
    timings: dict[str, float],
    check: Report | None,
) -> Report:
    """:func:`phgs_cli.pipeline.compact_gaussians`' report (``layers``:
    :func:`layer_entries`; ``check``: :func:`check_entries`, None where none ran)."""
    return {
        "method": method,
        "score": score,
        "seed": seed,
        "refine_steps": refine_steps,
        "refine_steps_default": refine_steps_default,
        "gaussians_before": gaussians_before,
        "gaussians_after": gaussians_after,
        "keep_ratio": gaussians_after / gaussians_before,
        **layers,
        "timings_s": timings,
        **(check or {}),
    }


def unrefined_report(refined: Report, unrefined: Report, warning: str) -> Report:
    """``unrefined``'s report standing in for ``refined``'s, whose set had non-finite values:
    the default-steps flag and the warnings carried over, ``warning`` added."""
    unrefined["refine_steps_default"] = refined["refine_steps_default"]
    unrefined["warnings"] = [*refined.get("warnings", []), warning]
    return unrefined


def drop_dense_psnr(report: Report) -> None:
    """Remove the dense set's PSNR at the source view (where its target is the dense render
    itself, it measures only the anti-aliasing)."""
    if "source_view" in report:
        report["source_view"].pop("psnr_dense_vs_source", None)


def no_view_entries(views, why: str) -> Report:
    """The source views' part where none could be derived (``views``:
    :class:`phgs_cli.views.sources.Views`)."""
    return {"camera": None, "source_target": None, "source_views": [],
            "views_source": views.source, "view_notes": list(views.notes), "timings_s": {},
            "warning": f"no source view ({why}): merged without a fit"}  # fmt: skip


def view_entries(views, origin: str, prepared) -> Report:
    """The source views' part: the first view's camera (``origin``), each view's target
    (``prepared``: :func:`phgs_cli.views.targets.prepare_targets`' result)."""
    return {
        "camera": origin,
        "source_target": prepared.kinds[0] if len(views) == 1 else "per view",
        "source_views": [
            {"origin": o, "target": k}
            for o, k in zip(prepared.origins, prepared.kinds, strict=True)
        ],
        "views_source": views.source,
        "view_notes": list(views.notes),
        "timings_s": {"dense_targets": prepared.seconds} if prepared.seconds else {},
    }


def file_report(
    *,
    input_path: str,
    output_path: str,
    image: str | None,
    layout: str,
    views: Report,
    sh_degree: int,
    dropped_invalid: int,
    reduction: Report,
    gaussians_before: int,
    floats_before: int,
    floats_after: int,
    gaussians_after: int,
    file_bytes_before: int,
    file_bytes_after: int,
    max_file_bytes: int | None,
    format_name: str,
    sidecar: str | None,
    warnings: list[str],
    format_warnings: list[str],
    timings: dict[str, float],
) -> Report:
    """:func:`phgs_cli.pipeline.compact_file`'s report.

    Args:
        views: :func:`view_entries` or :func:`no_view_entries` without their ``timings_s`` and
            ``warning``.
        reduction: :func:`reduction_report` of the set written.
        gaussians_before: the input's count, invalid rows dropped included.
        warnings: the reader's and the source views' warnings, before the reduction's.
        format_warnings: what the output format loses, after the reduction's.
        timings: every stage's seconds, in order.
    """
    f32_before, f32_after = gaussians_before * floats_before * 4, gaussians_after * floats_after * 4
    full: Report = {
        "input": input_path,
        "output": output_path,
        "image": image,
        "camera": views.pop("camera"),
        "layout": layout,
        **views,
        "sh_degree": sh_degree,
        "dropped_invalid": dropped_invalid,
        **reduction,
        "gaussians_before": gaussians_before,
        "floats_per_gaussian_before": floats_before,
        "floats_per_gaussian_after": floats_after,
        "float32_bytes_before": f32_before,
        "float32_bytes_after": f32_after,
        "file_bytes_before": file_bytes_before,
        "file_bytes_after": file_bytes_after,
        "max_file_bytes": max_file_bytes,
        "format": format_name,
        "bytes_per_gaussian_after": file_bytes_after / max(gaussians_after, 1),
        "sidecar": sidecar,
        "reduction_float32": 1.0 - f32_after / f32_before,
        "reduction_file": 1.0 - file_bytes_after / file_bytes_before,
    }
    if warnings:
        full["warnings"] = [*warnings, *full.get("warnings", [])]
    if format_warnings:
        full["warnings"] = full.get("warnings", []) + format_warnings
    full["timings_s"] = timings
    return full
