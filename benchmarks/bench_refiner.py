"""The refiner on the benchmark's test split: T = 0..4 rows, IM vs RM, and runtime.

For every scene, criterion (IM, RM) and keep ratio (0.25, 0.5, 0.75) the pruned set is
refined for 4 steps with the given weights and evaluated at the target views after each step
(T = 0 is pruning only); PSNR/SSIM with the paper's 5% border crop. Then the runtime of a
whole ``phgs compact --keep 0.5 -T 4`` process on a Flash3D-size file (286,720 -> 143,360
Gaussians; median of 3, peak RSS) and the novel-view render time of the compacted vs the
dense file (median of 5). Saves Markdown + JSON under ``--out``.

Usage::

    python benchmarks/bench_refiner.py --scenes DIR --weights weights/refiner.safetensors
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from installed import byte_compile  # noqa: E402 - benchmarks/ is on sys.path

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source, load_targets, scenes_of
from phgs_cli.raster import default_eps2d
from phgs_cli.reduce.prune import prune
from phgs_cli.reduce.scores import ScoreContext
from phgs_cli.refine import load_refiner
from phgs_cli.refine.refine import make_renderer, pixel_index, unroll
from phgs_cli.refine.train import tensors

RATIOS = (0.25, 0.5, 0.75)
CRITERIA = ("im", "random")
STEPS = 4


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def refined_sets(model, kept, src, eps2d):
    """The pruned set after 0..STEPS refinement steps (GaussianSets)."""
    from dataclasses import replace

    p, sh_rest = tensors(kept)
    idx, inside = pixel_index(kept.means, src.camera)
    img = torch.from_numpy(src.image.astype(np.float32))
    with torch.no_grad():
        outs = unroll(
            model, p, img, src.camera, idx, inside, STEPS, make_renderer(src.camera, sh_rest, eps2d)
        )
    sets = [kept]
    for params, _ in outs:
        sets.append(
            replace(
                kept,
                **{
                    k: params[k].numpy().astype(np.float32)
                    for k in ("means", "quats", "log_scales", "opacity_logits", "sh_dc")
                },
            )
        )
    return sets


def evaluate_scene(d: Path, model) -> dict:
    gs = read_gaussians(d / "dense.ply")
    src = load_source(d)
    views = load_targets(d)
    eps2d = default_eps2d(gs)
    row = {"scene": d.name, "dense": evaluate_gaussians(gs, views, with_lpips=False)}
    ctx = ScoreContext(gs, src.camera, src.image)
    for crit in CRITERIA:
        for r in RATIOS:
            kept = prune(gs, src.image, src.camera, r, score=crit, ctx=ctx)
            for t, s in enumerate(refined_sets(model, kept, src, eps2d)):
                m = evaluate_gaussians(s, views, with_lpips=False)
                row[f"{crit}@{r}@T{t}"] = {"psnr": m["psnr"], "ssim": m["ssim"], "n": len(s)}
    return row


def summarise(rows: list[dict]) -> dict:
    def mean(key, field):
        return float(np.mean([r[key][field] for r in rows]))

    out = {
        "scenes": len(rows),
        "dense": {"psnr": mean("dense", "psnr"), "ssim": mean("dense", "ssim")},
    }
    for key in rows[0]:
        if "@" in key:
            out[key] = {"psnr": mean(key, "psnr"), "ssim": mean(key, "ssim")}
    return out


def runtime(scene: Path, weights: Path, runs: int = 3) -> dict:
    """Whole-process compact -T 4 and render throughput, on this scene's Flash3D-size file."""
    ply = scene / "dense.ply"
    n = len(read_gaussians(ply))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "c.ply"
        cmd = [
            sys.executable,
            "-m",
            "phgs_cli",
            "compact",
            str(ply),
            "--image",
            str(scene / "source.png"),
            "--camera",
            str(scene / "camera.json"),
            "--keep",
            "0.5",
            "-T",
            "4",
            "--weights",
            str(weights),
            "-o",
            str(out),
            "--force",
            "--quiet",
        ]
        subprocess.run(cmd, check=True)  # warm the JIT cache and the page cache
        walls, rss = [], []
        for _ in range(runs):
            t = time.perf_counter()
            proc = subprocess.Popen(cmd)
            _, status, usage = os.wait4(proc.pid, 0)
            walls.append(time.perf_counter() - t)
            rss.append(usage.ru_maxrss * 1024 / 1e6)  # KiB -> MB (10^6 bytes)
            assert os.waitstatus_to_exitcode(status) == 0
        small = read_gaussians(out)
        dense = read_gaussians(ply)
        cam = load_targets(scene)[0].camera
        from phgs_cli.raster import render_image as render

        def med(gs):
            render(gs, cam)
            ts = []
            for _ in range(5):
                t = time.perf_counter()
                render(gs, cam)
                ts.append(time.perf_counter() - t)
            return statistics.median(ts)

        td, ts_ = med(dense), med(small)
    return {
        "gaussians_in": n,
        "gaussians_out": len(small),
        "compact_T4_wall_s_median": statistics.median(walls),
        "compact_T4_peak_rss_mb": max(rss),
        "render_dense_ms": td * 1000,
        "render_compact_ms": ts_ * 1000,
        "render_speedup": td / ts_,
    }


def markdown(s: dict, rt: dict | None, meta: dict) -> str:
    lines = [
        f"# Refiner on the test split ({s['scenes']} scenes)",
        "",
        f"Weights: `{meta.get('weights')}` ({meta.get('train_steps')} training steps). "
        "PSNR/SSIM at the target views, 5% border crop.",
        "",
        f"Dense: {s['dense']['psnr']:.2f} dB / {s['dense']['ssim']:.4f}",
        "",
        "| criterion | r | "
        + " | ".join(f"T={t}" for t in range(STEPS + 1))
        + " | gain T=4 vs T=0 |",
        "|---|---|" + "---|" * (STEPS + 2),
    ]
    for crit in CRITERIA:
        for r in RATIOS:
            vals = [s[f"{crit}@{r}@T{t}"]["psnr"] for t in range(STEPS + 1)]
            lines.append(
                f"| {crit.upper() if crit == 'im' else 'RM'} | {r} | "
                + " | ".join(f"{v:.2f}" for v in vals)
                + f" | {vals[-1] - vals[0]:+.2f} |"
            )
    im, rm = s[f"im@0.5@T{STEPS}"]["psnr"], s[f"random@0.5@T{STEPS}"]["psnr"]
    lines += [
        "",
        f"At r=0.5, T=4: IM {im - s['dense']['psnr']:+.2f} dB vs dense, IM - RM {im - rm:+.2f} dB.",
    ]
    if rt:
        lines += [
            "",
            "## Runtime (this machine)",
            "",
            f"- `phgs compact --keep 0.5 -T 4` whole process, {rt['gaussians_in']:,} -> "
            f"{rt['gaussians_out']:,} Gaussians: median {rt['compact_T4_wall_s_median']:.2f} s, "
            f"peak RSS {rt['compact_T4_peak_rss_mb']:.0f} MB",
            f"- novel-view render: dense {rt['render_dense_ms']:.0f} ms, compacted "
            f"{rt['render_compact_ms']:.0f} ms "
            f"({(rt['render_speedup'] - 1) * 100:+.0f}% throughput)",
        ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", required=True, type=Path)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "refiner")
    ap.add_argument("--no-runtime", action="store_true")
    ap.add_argument(
        "--runtime-scene",
        type=Path,
        default=None,
        help="Scene whose dense.ply times compact -T 4 (default: the first scene); use a "
        "256x384 Flash3D-preset scene for the Flash3D-size figure (286,720 Gaussians).",
    )
    ap.add_argument("--runtime-only", action="store_true", help="only the runtime figures")
    args = ap.parse_args(argv)
    byte_compile()
    model, meta = load_refiner(args.weights)
    dirs = scenes_of(args.scenes)[: args.n]
    if args.runtime_only:
        weights = args.weights or Path("weights/refiner.safetensors")
        print(json.dumps(runtime(args.runtime_scene or dirs[0], weights), indent=2))
        return 0
    rows = []
    for i, d in enumerate(dirs):
        t = time.perf_counter()
        rows.append(evaluate_scene(d, model))
        log(f"[{i + 1}/{len(dirs)}] {d.name} in {time.perf_counter() - t:.1f} s")
    s = summarise(rows)
    weights = args.weights or "bundled"
    rt = (
        None
        if args.no_runtime
        else runtime(
            args.runtime_scene or dirs[0], args.weights or Path("weights/refiner.safetensors")
        )
    )
    meta = {"weights": str(weights), "train_steps": meta.get("train_steps")}
    md = markdown(s, rt, meta)
    print(md)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text(md)
    args.out.with_suffix(".json").write_text(
        json.dumps({"summary": s, "runtime": rt, "meta": meta, "scenes": rows}, indent=2)
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
