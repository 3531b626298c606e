"""``phgs eval``: PSNR/SSIM of .ply files at a scene's target views, in one table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.console import err, human_bytes, print_json
from phgs_cli.cli.options import JsonOpt, QuietOpt
from phgs_cli.errors import UsageError
from phgs_cli.evaluate.metrics import DEFAULT_CROP


def eval_cmd(
    scene: Annotated[
        Path, typer.Argument(help="Scene folder (targets/NN.png + NN.json) or manifest.json.")
    ],
    plys: Annotated[
        list[str],
        typer.Argument(help=".ply files; with a manifest, file names inside each scene folder."),
    ],
    crop: Annotated[
        float, typer.Option("--crop", help="Border fraction cropped on each side.")
    ] = DEFAULT_CROP,
    eps2d: Annotated[
        float | None,
        typer.Option("--eps2d", help="Rasterizer 2D dilation (default 0 for SHARP, else 0.3)."),
    ] = None,
    drop_invalid: Annotated[
        bool,
        typer.Option(
            "--drop-invalid", help="Drop Gaussians with NaN/Inf instead of refusing the file."
        ),
    ] = False,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
) -> int:
    """Render each .ply at every target view; report PSNR, SSIM, #G, storage and file size.

    Example: phgs eval scene/ scene/dense.ply scene/dense.compact.ply --json
    """
    from phgs_cli.evaluate import evaluate_many

    if not 0 <= crop < 0.5:
        raise UsageError("--crop must be in [0, 0.5)")
    doc = evaluate_many(scene, plys, crop=crop, eps2d=eps2d, drop_invalid=drop_invalid)
    if json_out:
        print_json(doc)
    elif not quiet:
        _render(doc)
    return 0


def _render(doc: dict) -> None:
    from rich.table import Table

    n = len(doc["scenes"])
    views = sum(len(s["views"]) for s in doc["scenes"])
    t = Table(
        title=f"phgs eval: {n} scene(s), {views} target view(s), crop {doc['crop']:.0%}",
        title_justify="left",
    )
    cols = ("file", "format", "PSNR", "SSIM", "LPIPS", "#G", "float32 n*C*4", "file size", "B/G",
            "render s")  # fmt: skip
    for col in cols:
        t.add_column(col, justify="left" if col in ("file", "format") else "right")
    for r in doc["summary"]:
        t.add_row(
            Path(r["ply"]).name, r["format"], f"{r['psnr']:.2f}", f"{r['ssim']:.4f}",
            "n/a" if r["lpips"] is None else f"{r['lpips']:.4f}",
            f"{r['gaussians']:,.0f}", human_bytes(r["float32_bytes"]),
            human_bytes(r["file_bytes"]), f"{r['bytes_per_gaussian']:.1f}", f"{r['render_s']:.1f}",
        )  # fmt: skip
    err.print(t)
    if not doc["lpips"]["available"]:
        err.print(f"LPIPS unavailable: {doc['lpips']['detail']}", markup=False)
