"""``phgs synth``: generate procedural benchmark scenes (ray-cast views + simulated backbone)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.console import err, print_json
from phgs_cli.cli.options import ForceOpt, JsonOpt, QuietOpt
from phgs_cli.errors import OutputError, UsageError
from phgs_cli.synth.defaults import (
    DEFAULT_FIT_STEPS,
    DEFAULT_PRESET,
    DEFAULT_SIZE,
    DEFAULT_TARGETS,
    PRESETS,
)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size {text!r}: expected HEIGHTxWIDTH, e.g. 256x384") from None
    if h < 16 or w < 16:
        raise UsageError(f"--size {text!r}: at least 16x16")
    return h, w


def synth(
    out_dir: Annotated[
        Path, typer.Argument(help="Folder for the scene folders and manifest.json.")
    ],
    scenes: Annotated[int, typer.Option("--scenes", "-n", help="Number of scenes.")] = 1,
    seed: Annotated[
        int | None,
        typer.Option("--seed", help="First seed (default: the first seed of --split)."),
    ] = None,
    split: Annotated[
        str | None,
        typer.Option("--split", help="Take seeds from a fixed split: train, val or test."),
    ] = None,
    preset: Annotated[
        str, typer.Option("--preset", help="Simulated backbone: flash3d or sharp.")
    ] = DEFAULT_PRESET,
    family: Annotated[
        str,
        typer.Option(
            "--family",
            help="preset: the preset's backbone; varied: scale rule, opacities, second "
            "layer, depth error, SH degree 0/1/3, fit and row order drawn per scene "
            "(flash3d preset); wide: as varied, with rooms, textures and lighting from "
            "wider ranges.",
        ),
    ] = "preset",
    size: Annotated[str, typer.Option("--size", help="View size HEIGHTxWIDTH.")] = "{}x{}".format(
        *DEFAULT_SIZE
    ),
    targets: Annotated[
        int, typer.Option("--targets", help="Target views per scene.")
    ] = DEFAULT_TARGETS,
    fit_steps: Annotated[
        int | None,
        typer.Option(
            "--fit-steps",
            help="Steps of the brief fit that makes the backbone behave like a trained one "
            f"(0: none, much faster, blurrier). Default {DEFAULT_FIT_STEPS}.",
        ),
    ] = None,
    views: Annotated[
        int,
        typer.Option(
            "--views",
            help="Context views the backbone ran from: above 1, each view's grid (the source "
            "moved sideways by a tenth of its median depth per view) concatenated in one "
            "world frame, plus views.json (flash3d preset, preset family).",
        ),
    ] = 1,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
) -> int:
    """Generate scenes: source.png, camera.json, dense.ply, targets/NN.png + NN.json each.

    Example: phgs synth /data/phgs-test --split test --scenes 30
    """
    from phgs_cli.synth.families import DRAWN_FAMILIES, FAMILIES
    from phgs_cli.synth.generate import generate_split, scene_name
    from phgs_cli.synth.splits import SPLITS, split_of

    if preset not in PRESETS:
        raise UsageError(f"--preset {preset!r}: expected one of {', '.join(PRESETS)}")
    if family not in FAMILIES:
        raise UsageError(f"--family {family!r}: expected one of {', '.join(FAMILIES)}")
    if family in DRAWN_FAMILIES and preset != "flash3d":
        raise UsageError(
            f"--family {family} simulates Flash3D-layout files only (--preset flash3d)"
        )
    if scenes < 1:
        raise UsageError("--scenes must be at least 1")
    if views < 1:
        raise UsageError("--views must be at least 1")
    if views > 1 and (preset != "flash3d" or family != "preset"):
        raise UsageError("--views above 1 needs --preset flash3d and --family preset")
    if targets < 1:
        raise UsageError("--targets must be at least 1")
    hw = _parse_size(size)
    if split is not None and split not in SPLITS:
        raise UsageError(f"--split {split!r}: expected one of {', '.join(SPLITS)}")
    if seed is None:
        seed = SPLITS[split].start if split else SPLITS["train"].start
    if split is not None and (seed not in SPLITS[split] or seed + scenes - 1 not in SPLITS[split]):
        r = SPLITS[split]
        raise UsageError(
            f"seeds {seed}..{seed + scenes - 1} leave split {split} ({r.start}..{r.stop - 1})"
        )
    seeds = list(range(seed, seed + scenes))
    names = [scene_name(split_of(s), s) for s in seeds]
    if not force:
        existing = [n for n in names if (out_dir / n / "dense.ply").exists()]
        if existing:
            raise OutputError(
                f"already holds {existing[0]} (and {len(existing) - 1} more); "
                "pass --force to overwrite",
                out_dir,
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    steps = DEFAULT_FIT_STEPS if fit_steps is None else fit_steps

    def progress(i: int, n: int, meta: dict) -> None:
        if quiet or json_out:
            return
        fit = meta["fit"]
        fit_txt = (
            f", fit {fit['source_psnr_before']:.1f} -> {fit['source_psnr_after']:.1f} dB"
            if fit
            else ""
        )
        err.print(
            f"[{i}/{n}] {meta['name']}: {meta['gaussians']:,} Gaussians, "
            f"{meta['timings_s']['total']:.1f} s{fit_txt}",
            markup=False,
        )

    info = {"split": split, "fit_steps": steps, "family": family}
    if views > 1:
        info["views"] = views
    metas = generate_split(
        out_dir, seeds, preset=preset, size=hw,
        info=info, progress=progress,
        n_targets=targets, fit_steps=steps, family=family, views=views, force=True,
    )  # fmt: skip
    manifest = out_dir / "manifest.json"
    doc = {"out_dir": str(out_dir), "manifest": str(manifest), "scenes": metas}
    if json_out:
        print_json(doc)
    elif not quiet:
        err.print(f"wrote {scenes} scene(s) and {manifest}", markup=False)
    return 0
