"""Rate-distortion per format: target-view PSNR against file bytes, phgs beside splat-transform.

For each scene folder and keep ratio, one reduction per tool:

- phgs: ``phgs compact --keep R`` (its defaults) to ``.ply``, then that set written in each
  format by phgs's writers (the bytes ``phgs compact -o NAME.FMT`` writes: the reduction does
  not depend on the output format);
- splat-transform 3.10.2: ``-g cpu -d P%`` to ``.ply``, then converted to each format it writes
  by splat-transform itself (``.ply -> .FMT``; its .sog is left out: on SH-degree-1 files it
  did not finish in 30 minutes here, see ``formats_flash3d_20000.md``).

Each file is read back (phgs's readers) and scored at the scene's target views. Writes the
JSON, a Markdown table (mean PSNR and mean bytes per tool, format and ratio) and a plot with
one curve per tool and format (PSNR against MB, the keep ratios along each curve).

Usage::

    python benchmarks/bench_rd_formats.py --set flash=DIR --n 3 --ratios 0.1 0.25 0.5 \\
        --cache /work/st --out benchmarks/results/rd_formats_flash3d3
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.io.formats import read_any, write_any
from phgs_cli.io.scene import load_targets, scenes_of
from phgs_cli.raster import default_eps2d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import DEFAULT_CACHE, phgs_cmd, splat_transform, timed  # noqa: E402

PHGS_FORMATS = ["ply", "compressed.ply", "spz", "sog", "splat"]
ST_FORMATS = ["ply", "compressed.ply", "spz"]


def score(path: Path, views, eps2d: float) -> dict:
    # Every file with the dense file's dilation: a SHARP-layout set written in another format
    # (or by splat-transform) loses the layout and with it SHARP's 0.
    gs = read_any(path)
    m = evaluate_gaussians(gs, views, with_lpips=False, eps2d=eps2d)
    return {"psnr": m["psnr"], "bytes": path.stat().st_size, "n": len(gs)}


def run_scene(scene: Path, ratios, st: list[str]) -> dict:
    views = load_targets(scene)
    eps2d = default_eps2d(read_any(scene / "dense.ply"))
    row: dict = {"scene": scene.name, "dense": score(scene / "dense.ply", views, eps2d)}
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for r in ratios:
            base = t / "phgs.ply"
            timed(phgs_cmd(scene, r, base, []))
            gs = read_any(base)
            for fmt in PHGS_FORMATS:
                out = base if fmt == "ply" else t / f"phgs.{fmt}"
                if fmt != "ply":
                    write_any(gs, out)
                row[f"phgs {fmt}@{r}"] = score(out, views, eps2d)
            st_base = t / "st.ply"
            pct = f"{round(r * 100, 4):g}%"
            timed([*st, "-g", "cpu", "-q", "-w", str(scene / "dense.ply"), "-d", pct, str(st_base)])
            for fmt in ST_FORMATS:
                out = st_base if fmt == "ply" else t / f"st.{fmt}"
                if fmt != "ply":
                    timed([*st, "-g", "cpu", "-q", "-w", str(st_base), str(out)])
                row[f"splat-transform {fmt}@{r}"] = score(out, views, eps2d)
    return row


def curves(results: dict) -> dict[str, dict[float, tuple[float, float]]]:
    """(tool format) -> ratio -> (mean MB, mean PSNR) over the scenes."""
    out: dict = {}
    rows = [row for s in results["sets"].values() for row in s.values()]
    keys = sorted({k for row in rows for k in row if "@" in k})
    for k in keys:
        name, _, r = k.rpartition("@")
        got = [row[k] for row in rows if k in row]
        mb = float(np.mean([g["bytes"] for g in got])) / 1e6
        out.setdefault(name, {})[float(r)] = (mb, float(np.mean([g["psnr"] for g in got])))
    return out


def summarise(results: dict) -> str:
    rows = [row for s in results["sets"].values() for row in s.values()]
    dense_psnr = np.mean([row["dense"]["psnr"] for row in rows])
    dense_mb = np.mean([row["dense"]["bytes"] for row in rows]) / 1e6
    lines = [
        "# Rate-distortion per format: phgs vs splat-transform 3.10.2",
        "",
        f"{len(rows)} scene(s); dense .ply {dense_mb:.2f} MB, {dense_psnr:.2f} dB. Target-view "
        "PSNR (dB, 5% crop) of each file read back, and its size in MB (10^6 bytes), means "
        "over the scenes.",
        "",
        "| tool | format | " + " | ".join(f"r = {r:g}" for r in results["ratios"]) + " |",
        "|---|---|" + "---|" * len(results["ratios"]),
    ]
    for name, by_r in curves(results).items():
        tool, _, fmt = name.rpartition(" ")
        cells = [
            f"{by_r[r][1]:.2f} dB, {by_r[r][0]:.2f} MB" if r in by_r else "-"
            for r in results["ratios"]
        ]
        lines.append(f"| {tool} | {fmt} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = {f: f"C{i}" for i, f in enumerate(PHGS_FORMATS)}  # one colour per format
    for name, by_r in curves(results).items():
        rs = sorted(by_r)
        tool, _, fmt = name.rpartition(" ")
        style = "-" if tool == "phgs" else "--"
        xs, ys = [by_r[r][0] for r in rs], [by_r[r][1] for r in rs]
        ax.plot(xs, ys, style, marker="o", color=colours[fmt], label=name)
    rows = [row for s in results["sets"].values() for row in s.values()]
    ax.axhline(np.mean([row["dense"]["psnr"] for row in rows]), color="k", lw=0.8, ls=":",
               label="dense .ply")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("file size (MB, log scale)")
    ax.set_ylabel("target-view PSNR (dB)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", action="append", required=True, metavar="NAME=DIR")
    ap.add_argument("--n", type=int, default=None, help="first N scenes of each set")
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    ap.add_argument("--out", type=Path, required=True, help="output prefix (.json, .md, .png)")
    ap.add_argument("--report-only", action="store_true", help="table and plot from --out's JSON")
    args = ap.parse_args()
    json_path = args.out.with_suffix(".json")
    results = json.loads(json_path.read_text()) if json_path.exists() else {"sets": {}}
    if args.report_only:
        args.out.with_suffix(".md").write_text(summarise(results))
        plot(results, args.out.with_suffix(".png"))
        return
    results.update(ratios=args.ratios, machine=f"{os.cpu_count()} CPUs")
    st = splat_transform(args.cache)
    for spec in args.set:
        name, _, folder = spec.partition("=")
        done = results["sets"].setdefault(name, {})
        for scene in scenes_of(folder)[: args.n]:
            if scene.name in done:
                continue
            done[scene.name] = run_scene(scene, args.ratios, st)
            print(f"{name} {scene.name} done", file=sys.stderr, flush=True)
            tmp = json_path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(results, indent=1))
            os.replace(tmp, json_path)
    args.out.with_suffix(".md").write_text(summarise(results))
    plot(results, args.out.with_suffix(".png"))
    print(args.out.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
