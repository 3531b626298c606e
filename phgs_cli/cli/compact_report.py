"""What ``phgs compact`` shows a person: the report of one scene on stderr."""

from __future__ import annotations

from phgs_cli.cli.console import err, human_bytes


def print_report(rep: dict) -> None:
    """The report of one scene as a table and a few lines on stderr."""
    from rich.table import Table

    t = Table(title=f"phgs compact: {rep['input']} -> {rep['output']}", title_justify="left")
    t.add_column("")
    t.add_column("before", justify="right")
    t.add_column("after", justify="right")
    t.add_column("reduction", justify="right")
    ng0, ng1 = rep["gaussians_before"], rep["gaussians_after"]
    t.add_row("Gaussians", f"{ng0:,}", f"{ng1:,}", f"{1 - ng1 / ng0:.1%}")
    t.add_row(
        "floats per Gaussian (C)",
        str(rep["floats_per_gaussian_before"]),
        str(rep["floats_per_gaussian_after"]),
        "",
    )
    t.add_row(
        "float32 storage n*C*4",
        human_bytes(rep["float32_bytes_before"]),
        human_bytes(rep["float32_bytes_after"]),
        f"{rep['reduction_float32']:.1%}",
    )
    t.add_row(
        "file size",
        human_bytes(rep["file_bytes_before"]),
        f"{human_bytes(rep['file_bytes_after'])} ({rep['format']})",
        f"{rep['reduction_file']:.1%}",
    )
    t.add_row(
        "bytes per Gaussian",
        f"{rep['file_bytes_before'] / ng0:.1f}",
        f"{rep['bytes_per_gaussian_after']:.1f}",
        "",
    )
    for layer, n0 in rep["layers_before"].items():
        n1 = rep["layers_after"].get(layer, 0)
        t.add_row(f"layer {layer}", f"{n0:,}", f"{n1:,}", f"kept {n1 / n0:.1%}")
    err.print(t)
    sv = rep.get("source_view")
    if sv:
        parts = []
        if "psnr_dense_vs_source" in sv:
            parts.append(f"dense {sv['psnr_dense_vs_source']:.2f} dB")
        if "psnr_pruned_vs_source" in sv:
            parts.append(f"pruned {sv['psnr_pruned_vs_source']:.2f} dB")
        parts.append(f"output {sv['psnr_output_vs_source']:.2f} dB")
        target = "image" if rep.get("source_target", "image") == "image" else "dense render"
        err.print(
            f"source-view PSNR vs the source {target}: " + ", ".join(parts)
            + f"; output vs dense {sv['psnr_output_vs_dense']:.2f} dB"
        )  # fmt: skip
    views = rep.get("source_views") or []
    if len(views) > 1 or rep.get("source_target", "image") != "image":
        names = "; ".join(f"{v['origin']} ({v['target']})" for v in views)
        err.print(f"source views: {names or 'none'}")
    for note in rep.get("view_notes", []):
        err.print(f"note: {note}")
    if rep.get("sidecar"):
        err.print(f"the camera and extra elements the format cannot hold: {rep['sidecar']}")
    steps = rep["refine_steps"]
    how = f"refined {steps} steps" if steps else "not refined"
    if rep["refine_steps_default"]:
        how += f" (the weights' default at r = {rep['keep_ratio']:.2f}; -T N sets it)"
    if "fit_step_kept" in rep:
        how += f", fit step {rep['fit_step_kept']} of {rep['fit_steps']} kept"
    if rep.get("fit_unseen_shrunk"):
        how += f", {rep['fit_unseen_shrunk']:,} Gaussians no fit view shows shrunk"
    if rep.get("antialias_dropped"):
        how += f" ({rep['antialias_dropped']})"
    method = "merge" if rep["method"] == "merge" else f"prune by {rep['score']}, seed {rep['seed']}"
    timings = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in rep["timings_s"].items())
    err.print(f"{method}, camera {rep['camera']}, {how}; {timings}")
