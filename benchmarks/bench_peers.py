"""phgs beside PlayCanvas splat-transform on the same scenes: quality, time, render speed.

For every scene folder of every named set and every keep ratio, the same dense.ply goes
through

- ``phgs compact --keep R`` (the CLI with its defaults, plus any ``--config NAME=ARGS``; the
  token ``--no-image`` in ARGS leaves ``--image`` out, so the fit matches the dense file's
  render at the source camera: the image-free mode). A scene folder with ``views.json``
  (``make_rgbd_scenes.py --views K``) runs with ``--views views.json``, or with
  ``--no-image`` with one ``--camera`` per source view (the dense renders there),
- ``splat-transform -g cpu dense.ply -d P%`` (3.10.2, installed with npm into a cache folder),

and each output is scored at the scene's target views (PSNR / SSIM, 5% border crop) and at
the source view (PSNR against the source photo), with each tool's wall time (whole process)
and the render time of its output at the target views. Results are written as JSON after
every scene (a killed run resumes where it stopped), then a Markdown table (means, the
paired difference phgs - splat-transform with its standard error, and how many scenes phgs
wins) and a rate-distortion plot (target PSNR against keep ratio, one curve per tool and set).

Usage::

    python benchmarks/bench_peers.py --set flash30=DIR --set real7=DIR --n 10 \\
        --ratios 0.1 0.25 0.5 0.75 --out benchmarks/results/peers
    # the image-free mode alone
    python benchmarks/bench_peers.py --set ... --no-default --config "imagefree=--no-image" ...
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.evaluate.metrics import psnr
from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source, load_targets, scenes_of
from phgs_cli.raster import default_eps2d
from phgs_cli.raster import render_image as render

ST_VERSION = "3.10.2"
ST_PACKAGE = f"@playcanvas/splat-transform@{ST_VERSION}"
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "phgs-peers"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def splat_transform(cache: Path) -> list[str]:
    """The pinned splat-transform command, installed with npm into ``cache`` if missing."""
    cache = cache.resolve()  # the commands run in another folder (timed)
    cli = cache / "node_modules" / "@playcanvas" / "splat-transform" / "bin" / "cli.mjs"
    if not cli.exists():
        if shutil.which("npm") is None:
            raise SystemExit("bench_peers: npm is needed to install splat-transform")
        cache.mkdir(parents=True, exist_ok=True)
        log(f"installing {ST_PACKAGE} into {cache}")
        subprocess.run(
            ["npm", "install", "--silent", "--prefix", str(cache), ST_PACKAGE], check=True
        )
    out = subprocess.run(["node", str(cli), "--version"], capture_output=True, text=True)
    if ST_VERSION not in out.stdout + out.stderr:
        raise SystemExit(f"bench_peers: {cli} is not splat-transform {ST_VERSION}")
    return ["node", str(cli)]


def timed(cmd: list[str]) -> float:
    """Wall seconds of ``cmd``, run in the temporary folder: ``python -m phgs_cli`` imports
    from its working folder first, so a run started from a checkout's root would take that
    checkout's phgs instead of the one on ``PYTHONPATH`` (an experiment tree)."""
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tempfile.gettempdir())
    dt = time.perf_counter() - t
    if res.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return dt


def score(gs, views, src, eps2d: float) -> dict:
    """Target-view PSNR / SSIM, render time per target view, source-view PSNR.

    Every file of a scene is rendered with the dense file's dilation: splat-transform writes a
    SHARP-layout input as a plain 3DGS .ply, whose own default (0.3 instead of SHARP's 0)
    would render it through a different filter than the dense file and phgs's output.
    """
    m = evaluate_gaussians(gs, views, with_lpips=False, eps2d=eps2d)
    s = psnr(render(gs, src.camera, eps2d), src.image, crop=0.0)
    return {
        "n": len(gs),
        "psnr": m["psnr"],
        "ssim": m["ssim"],
        "source_psnr": s,
        "render_s": m["render_s"] / len(views),
    }


NO_IMAGE = "--no-image"  # a config token, not a phgs option: run without --image


def source_view_args(scene: Path, with_images: bool) -> list[str]:
    """phgs's source-view flags for a scene folder.

    A folder with ``views.json`` (several source views) gives ``--views``; without images,
    one ``--camera`` per entry instead, so the fit matches the dense renders at every source
    camera. Other folders give ``--image source.png --camera camera.json`` (no ``--image``
    without images).

    Raises:
        ValueError: a views file entry whose camera is not a file (no ``--camera`` for it).
    """
    views = scene / "views.json"
    if not views.is_file():
        image = ["--image", str(scene / "source.png")] if with_images else []
        return [*image, "--camera", str(scene / "camera.json")]
    if with_images:
        return ["--views", str(views)]
    entries = json.loads(views.read_text())
    entries = entries["views"] if isinstance(entries, dict) else entries
    args = []
    for n, e in enumerate(entries):
        if not isinstance(e.get("camera"), str):
            raise ValueError(f"{views}: entry {n}: the camera is not a file name")
        args += ["--camera", str(scene / e["camera"])]
    return args


def phgs_cmd(scene: Path, ratio: float, out: Path, extra: list[str]) -> list[str]:
    """``phgs compact`` on a scene folder, with absolute paths (it may run in any folder)."""
    scene, out = Path(scene).resolve(), Path(out).resolve()
    cmd = [sys.executable, "-m", "phgs_cli", "compact", str(scene / "dense.ply")]
    cmd += source_view_args(scene, with_images=NO_IMAGE not in extra)
    extra = [a for a in extra if a != NO_IMAGE]
    return cmd + ["--keep", str(ratio), "-o", str(out), "--quiet", "--force", *extra]


def run_scene(
    scene: Path, ratios, configs: dict[str, list[str]], st: list[str], row: dict | None = None
) -> dict:
    """Score every tool at every ratio on one scene; entries already in ``row`` are kept."""
    dense = read_gaussians(scene / "dense.ply")
    views, src = load_targets(scene), load_source(scene)
    eps2d = default_eps2d(dense)
    row = dict(row or {})
    if "dense" not in row:
        row.update(scene=scene.name, eps2d=eps2d, dense=score(dense, views, src, eps2d))
    with tempfile.TemporaryDirectory() as tmp:
        for r in ratios:
            for name, extra in configs.items():
                if f"{name}@{r}" in row:  # a tool added to a finished run runs alone
                    continue
                out = Path(tmp) / f"{name}.ply"
                wall = timed(phgs_cmd(scene, r, out, extra))
                row[f"{name}@{r}"] = {
                    **score(read_gaussians(out), views, src, eps2d),
                    "wall_s": wall,
                }
            if f"splat-transform@{r}" in row:
                continue
            out = Path(tmp) / "st.ply"
            pct = f"{round(r * 100, 4):g}%"
            wall = timed(
                [*st, "-g", "cpu", "-q", "-w", str(scene / "dense.ply"), "-d", pct, str(out)]
            )
            st_set = read_gaussians(out)
            row[f"splat-transform@{r}"] = {**score(st_set, views, src, eps2d), "wall_s": wall}
    return row


def summarise(results: dict, ratios, tools) -> str:
    lines = ["# phgs vs splat-transform 3.10.2 (`-g cpu -d P%`)", ""]
    lines.append(
        "Target-view PSNR (dB, 5% crop), mean over scenes; diff = tool - splat-transform, "
        "paired, +- standard error; wins = scenes where the tool is higher. Source = PSNR at "
        "the source view against the source photo; wall = whole process, median; render = "
        "one target view, median."
    )
    for set_name, rows in results["sets"].items():
        rows = list(rows.values())
        if not rows:
            continue
        dense = np.array([r["dense"]["psnr"] for r in rows])
        lines += ["", f"## {set_name} ({len(rows)} scenes, dense {dense.mean():.2f} dB)", ""]
        lines.append(
            "| keep | tool | PSNR | diff vs ST | wins | SSIM | source PSNR | wall s | render ms |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for r in sorted(ratios):
            key_st = f"splat-transform@{r}"
            if not all(key_st in x for x in rows):
                continue
            st = np.array([x[key_st]["psnr"] for x in rows])
            for tool in [*tools, "splat-transform"]:
                key = f"{tool}@{r}"
                if not all(key in x for x in rows):
                    continue
                v = [x[key] for x in rows]
                p = np.array([x["psnr"] for x in v])
                d = p - st
                se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
                diff = "" if tool == "splat-transform" else f"{d.mean():+.2f} +- {se:.2f}"
                wins = "" if tool == "splat-transform" else f"{int((d > 0).sum())}/{len(d)}"
                lines.append(
                    f"| {r:g} | {tool} | {p.mean():.2f} | {diff} | {wins} | "
                    f"{np.mean([x['ssim'] for x in v]):.4f} | "
                    f"{np.mean([x['source_psnr'] for x in v]):.2f} | "
                    f"{np.median([x['wall_s'] for x in v]):.2f} | "
                    f"{1000 * np.median([x['render_s'] for x in v]):.0f} |"
                )
    return "\n".join(lines) + "\n"


def plot(results: dict, ratios, tools, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log("matplotlib is not installed: no plot")
        return
    sets = [(k, list(v.values())) for k, v in results["sets"].items() if v]
    fig, axes = plt.subplots(1, len(sets), figsize=(4.2 * len(sets), 3.6), squeeze=False)
    for ax, (name, rows) in zip(axes[0], sets, strict=True):
        dense = np.mean([r["dense"]["psnr"] for r in rows])
        for tool in [*tools, "splat-transform"]:
            xs = sorted(r for r in ratios if all(f"{tool}@{r}" in x for x in rows))
            ys = [np.mean([x[f"{tool}@{r}"]["psnr"] for x in rows]) for r in xs]
            ax.plot(xs, ys, marker="o", label=tool)
        ax.axhline(dense, color="grey", ls="--", lw=1, label="dense")
        ax.set_title(f"{name} ({len(rows)} scenes)")
        ax.set_xlabel("keep ratio (Gaussians kept / dense)")
        ax.set_ylabel("target-view PSNR (dB)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", action="append", default=[], metavar="NAME=DIR")
    ap.add_argument("--n", type=int, default=None, help="first N scenes of each set")
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.1, 0.25, 0.5, 0.75])
    ap.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="NAME=ARGS",
        help="an extra phgs configuration, e.g. 'prune=--method prune' (default: phgs)",
    )
    ap.add_argument(
        "--no-default", action="store_true", help="run only the --config configurations"
    )
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    ap.add_argument("--out", type=Path, required=True, help="output prefix (.json, .md, .png)")
    ap.add_argument("--report-only", action="store_true", help="table and plot from --out's JSON")
    args = ap.parse_args()
    configs = {} if args.no_default else {"phgs": []}
    for c in args.config:
        name, _, extra = c.partition("=")
        configs[name] = shlex.split(extra)
    json_path = args.out.with_suffix(".json")
    results = json.loads(json_path.read_text()) if json_path.exists() else {"sets": {}}
    if args.report_only:
        # The configurations the JSON was run with, unless others are named.
        names = list(results.get("configs", configs)) if not args.config else list(configs)
        ratios = results.get("ratios", args.ratios)
        args.out.with_suffix(".md").write_text(summarise(results, ratios, names))
        plot(results, ratios, names, args.out.with_suffix(".png"))
        return
    if not args.set:
        ap.error("--set is required (but with --report-only)")
    st = splat_transform(args.cache)
    results.update(
        splat_transform=ST_VERSION,
        ratios=args.ratios,
        configs={k: shlex.join(v) for k, v in configs.items()},
        machine=f"{os.cpu_count()} CPUs, {os.uname().machine}",
    )
    for spec in args.set:
        name, _, folder = spec.partition("=")
        done = results["sets"].setdefault(name, {})
        scenes = scenes_of(Path(folder).resolve())[: args.n]
        for i, scene in enumerate(scenes):
            if scene.name in done and all(
                f"{t}@{r}" in done[scene.name]
                for t in [*configs, "splat-transform"]
                for r in args.ratios
            ):
                continue
            t = time.perf_counter()
            done[scene.name] = run_scene(scene, args.ratios, configs, st, done.get(scene.name))
            log(f"{name} {i + 1}/{len(scenes)} {scene.name}: {time.perf_counter() - t:.0f} s")
            tmp = json_path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(results, indent=1))
            os.replace(tmp, json_path)
    args.out.with_suffix(".md").write_text(summarise(results, args.ratios, list(configs)))
    plot(results, args.ratios, list(configs), args.out.with_suffix(".png"))
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
