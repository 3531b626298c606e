"""``phgs render``: render Gaussian files to PNG, with depth, alpha and comparison sheets."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.console import err, print_json
from phgs_cli.cli.options import ForceOpt, JsonOpt, QuietOpt

# 64 MP is 8192 x 8192, above any camera a backbone is run at; the render buffers grow with it.
DEFAULT_MAX_MEGAPIXELS = 64.0


def render(
    ply: Annotated[
        Path, typer.Argument(help="Gaussian file to render (.ply or a compressed format).")
    ],
    camera: Annotated[
        list[Path] | None,
        typer.Option("--camera", "-c", help="Camera JSON (repeat for several views); "
                     "default: the camera the file embeds or its NAME.camera.json sidecar."),
    ] = None,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="Output PNG (default IN.png).")
    ] = None,
    depth: Annotated[bool, typer.Option("--depth", help="Also write OUT.depth.png.")] = False,
    alpha: Annotated[bool, typer.Option("--alpha", help="Also write OUT.alpha.png.")] = False,
    eps2d: Annotated[
        float | None, typer.Option("--eps2d", help="2D dilation (default 0 for SHARP, else 0.3).")
    ] = None,
    compare: Annotated[
        Path | None,
        typer.Option("--compare", help="Another .ply: write a sheet of both renders and their "
                     "difference, with PSNR."),
    ] = None,
    background: Annotated[
        str, typer.Option("--background", help="Background colour r,g,b in [0, 1].")
    ] = "0,0,0",
    drop_invalid: Annotated[
        bool, typer.Option("--drop-invalid", help="Drop Gaussians with NaN/Inf instead of "
                           "refusing the file."),
    ] = False,
    max_megapixels: Annotated[
        float, typer.Option("--max-megapixels", help="Refuse cameras larger than this "
                            "(10^6 pixels; the render's buffers grow with it).")
    ] = DEFAULT_MAX_MEGAPIXELS,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
    force: ForceOpt = False,
) -> int:  # fmt: skip
    """Render IN.ply at its source camera (or the given ones) to PNG.

    Example: phgs render dense.ply --compare dense.compact.ply -o sheet.png
    """
    import numpy as np

    from phgs_cli.errors import CameraError, UsageError
    from phgs_cli.gaussians import check_valid
    from phgs_cli.io.camera import camera_from_ply, load_camera
    from phgs_cli.io.formats import read_any
    from phgs_cli.io.image import megapixels, save_image
    from phgs_cli.io.outputs import check_outputs

    try:
        bg = [float(x) for x in background.split(",")]
        if len(bg) != 3:
            raise ValueError
    except ValueError:
        raise UsageError(f"--background must be r,g,b, got {background!r}") from None
    if not (math.isfinite(max_megapixels) and max_megapixels > 0):
        raise UsageError(f"--max-megapixels must be a positive number, got {max_megapixels}")
    out = output or ply.with_suffix(".png")
    n_views = len(camera) if camera else 1
    names = [out] if n_views == 1 else [
        out.with_name(f"{out.stem}_{i:02d}{out.suffix or '.png'}") for i in range(n_views)
    ]  # fmt: skip
    planned = []
    for n in names:
        planned.append((n, "output"))
        if depth:
            planned.append((n.with_suffix(".depth.png"), "depth output"))
        if alpha:
            planned.append((n.with_suffix(".alpha.png"), "alpha output"))
    check_outputs([ply, compare, *(camera or [])], planned, force)
    gs, _ = check_valid(read_any(ply), str(ply), drop_invalid)
    other = None
    if compare is not None:
        other, _ = check_valid(read_any(compare), str(compare), drop_invalid)
    if camera:
        cams = [(str(c), load_camera(c)) for c in camera]
    else:
        cam = camera_from_ply(gs.header, str(ply)) if gs.header is not None else None
        if cam is None:
            raise CameraError("the file embeds no camera: pass --camera CAM.json", ply)
        cams = [("embedded", cam)]
    for origin, cam in cams:
        if cam.width * cam.height > max_megapixels * 1e6:
            raise CameraError(
                f"camera is {cam.width}x{cam.height} ({megapixels(cam.width * cam.height)} MP), "
                f"above the {max_megapixels:g} MP limit (--max-megapixels raises it)",
                None if origin == "embedded" else origin,
            )

    from phgs_cli.evaluate.render_views import colorize_depth, comparison_sheet
    from phgs_cli.raster import default_eps2d
    from phgs_cli.raster.numpy_api import render_layers

    results = []
    for (origin, cam), name in zip(cams, names, strict=True):
        t = time.perf_counter()
        e = default_eps2d(gs) if eps2d is None else eps2d
        r = render_layers(gs, cam, eps2d=e, background=bg)
        img = np.clip(r["image"], 0, 1)
        entry = {"camera": origin, "output": str(name), "width": cam.width, "height": cam.height,
                 "gaussians": len(gs), "seconds": 0.0}  # fmt: skip
        if other is not None:
            ro = render_layers(
                other, cam, eps2d=default_eps2d(other) if eps2d is None else eps2d, background=bg
            )
            sheet, p = comparison_sheet(
                img, np.clip(ro["image"], 0, 1),
                f"{ply.name}: {len(gs):,} Gaussians", f"{compare.name}: {len(other):,} Gaussians",
            )  # fmt: skip
            save_image(name, sheet, overwrite=force)
            entry.update(compare=str(compare), compare_gaussians=len(other), psnr=p)
        else:
            save_image(name, img, overwrite=force)
        if depth:
            save_image(
                name.with_suffix(".depth.png"),
                colorize_depth(r["depth"], r["alpha"]),
                overwrite=force,
            )
            entry["depth"] = str(name.with_suffix(".depth.png"))
        if alpha:
            save_image(
                name.with_suffix(".alpha.png"),
                np.repeat(r["alpha"][..., None], 3, 2),
                overwrite=force,
            )
            entry["alpha"] = str(name.with_suffix(".alpha.png"))
        entry["seconds"] = time.perf_counter() - t
        results.append(entry)
        if not (quiet or json_out):
            extra = f", PSNR vs {compare.name} {entry['psnr']:.2f} dB" if other is not None else ""
            err.print(f"wrote {name} ({cam.width}x{cam.height}, {entry['seconds']:.2f} s{extra})")
    if json_out:
        print_json(results[0] if len(results) == 1 else {"views": results})
    return 0
