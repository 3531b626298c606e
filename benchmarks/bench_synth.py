"""The paper's pruning tables, reproduced on the procedural benchmark's test split (T = 0).

Prints and saves (Markdown + JSON, and a rate-distortion PNG) under ``benchmarks/results/``:

1. the realism checks of the simulated backbone (source-view PSNR of the dense file, dense
   target-view PSNR, PSNR lost to uniform random pruning at r = 0.5 and 0.25);
2. the paper's Table 3 at r = 0.5: dense, IM, RM, opacity, edge, entropy, contribution,
   LightGaussian, PUP 3D-GS (PSNR, SSIM, #G);
3. IM vs RM at r in {0.25, 0.5, 0.75};
4. PSNR against keep ratio for IM and RM with the dense model as a star (as the paper's Fig. 6).

Scenes are generated on first use into ``--scenes`` (outside the repository by default) and
reused afterwards. Usage::

    python benchmarks/bench_synth.py --n 30 [--scenes ~/.cache/phgs/synth-test]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.io.camera import load_camera
from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source, load_targets
from phgs_cli.reduce.sampling import keep_count
from phgs_cli.reduce.scores import ScoreContext, select
from phgs_cli.synth.defaults import DEFAULT_FIT_STEPS
from phgs_cli.synth.generate import generate_split
from phgs_cli.synth.splits import split_seeds

TABLE3 = ["im", "random", "opacity", "edge", "entropy", "contribution", "lightgaussian", "pup"]
LABELS = {
    "dense": "Dense (Flash3D-like)",
    "im": "IM",
    "random": "RM",
    "opacity": "Opacity",
    "edge": "Edge",
    "entropy": "Entropy",
    "contribution": "Contribution",
    "lightgaussian": "LightGaussian",
    "pup": "PUP 3D-GS",
}
RATIOS = [0.25, 0.5, 0.75]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def ensure_scenes(root: Path, n: int, fit_steps: int, preset: str) -> list[Path]:
    def progress(i, total, meta):
        log(f"{meta['name']} ({i}/{total}) ready, made in {meta['timings_s']['total']:.1f} s")

    metas = generate_split(
        root, split_seeds("test", n), preset=preset, skip_existing=True, info={"split": "test"},
        progress=progress, fit_steps=fit_steps,
    )  # fmt: skip
    return [root / m["name"] for m in metas]


def evaluate_scene(d: Path, seed: int = 0) -> dict:
    gs = read_gaussians(d / "dense.ply")
    targets, src = load_targets(d), load_source(d)
    cam = load_camera(d / "camera.json").scaled_to(src.image.shape[1], src.image.shape[0])
    ctx = ScoreContext(gs, cam, src.image)
    res: dict = {"scene": d.name, "gaussians": len(gs)}
    res["source_psnr"] = evaluate_gaussians(gs, [src], with_lpips=False)["psnr"]
    res["dense"] = evaluate_gaussians(gs, targets, with_lpips=False)
    rng = np.random.default_rng(seed)
    res["uniform_random"] = {}
    for r in (0.5, 0.25):
        idx = np.sort(rng.choice(len(gs), keep_count(len(gs), keep=r), replace=False))
        res["uniform_random"][str(r)] = evaluate_gaussians(
            gs.subset(idx), targets, with_lpips=False
        )["psnr"]
    res["methods"] = {}
    for r in RATIOS:
        m = keep_count(len(gs), keep=r)
        names = TABLE3 if r == 0.5 else ["im", "random"]
        for name in names:
            t = time.perf_counter()
            try:
                idx = select(name, ctx, m, seed)
            except (ImportError, AttributeError, KeyError) as exc:
                res["methods"][f"{name}@{r}"] = {"unavailable": f"{type(exc).__name__}: {exc}"}
                continue
            t_score = time.perf_counter() - t
            ev = evaluate_gaussians(gs.subset(idx), targets, with_lpips=False)
            ev.pop("views")
            res["methods"][f"{name}@{r}"] = {**ev, "score_s": t_score}
    res["dense"].pop("views")
    return res


def mean_of(rows: list[dict], key: str, field: str):
    vals = [r["methods"][key][field] for r in rows if field in r["methods"].get(key, {})]
    return (float(np.mean(vals)), len(vals)) if vals else (None, 0)


def realism(rows: list[dict]) -> dict:
    dense_t = [r["dense"]["psnr"] for r in rows]
    src = [r["source_psnr"] for r in rows]
    drops = {
        r: np.asarray(dense_t) - np.asarray([row["uniform_random"][r] for row in rows])
        for r in ("0.5", "0.25")
    }
    return {
        "scenes": len(rows),
        "source_psnr_dense": float(np.mean(src)),
        "source_psnr_min": float(np.min(src)),
        "target_psnr_dense": float(np.mean(dense_t)),
        "target_psnr_range": [float(np.min(dense_t)), float(np.max(dense_t))],
        "random_drop_r0.5": float(drops["0.5"].mean()),
        "random_drop_r0.25": float(drops["0.25"].mean()),
        "random_drop_range_r0.5": [float(drops["0.5"].min()), float(drops["0.5"].max())],
        "random_drop_range_r0.25": [float(drops["0.25"].min()), float(drops["0.25"].max())],
    }


def scene_meta(d: Path) -> dict:
    p = d / "meta.json"
    return json.loads(p.read_text()) if p.exists() else {}


def summarise(rows: list[dict], metas: list[dict] | None = None) -> dict:
    dense_t = [r["dense"]["psnr"] for r in rows]
    metas = metas or []
    sizes = sorted({tuple(m["size"]) for m in metas if "size" in m})
    gen = [m["timings_s"]["total"] for m in metas if "timings_s" in m]
    fit = [m["timings_s"]["fit"] for m in metas if "fit" in m.get("timings_s", {})]
    summary = {
        "scenes": len(rows),
        "size": [list(s) for s in sizes],
        "generator_version": sorted({m.get("generator_version") for m in metas}),
        "fit_steps": sorted({(m.get("fit") or {}).get("steps", 0) for m in metas}),
        "generation_s": {
            "mean": float(np.mean(gen)) if gen else None,
            "max": float(np.max(gen)) if gen else None,
            "fit_mean": float(np.mean(fit)) if fit else None,
        },
        "realism": realism(rows),
        # The 12 scenes (seeds 20000-20011) the generator was first checked on.
        "realism_first12": realism(rows[:12]),
        "dense": {
            "psnr": float(np.mean(dense_t)),
            "ssim": float(np.mean([r["dense"]["ssim"] for r in rows])),
            "gaussians": float(np.mean([r["gaussians"] for r in rows])),
        },
        "methods": {},
    }
    keys = sorted({k for r in rows for k in r["methods"]})
    for k in keys:
        p, n = mean_of(rows, k, "psnr")
        s, _ = mean_of(rows, k, "ssim")
        g, _ = mean_of(rows, k, "gaussians")
        un = [
            r["methods"][k]["unavailable"] for r in rows if "unavailable" in r["methods"].get(k, {})
        ]
        summary["methods"][k] = {
            "psnr": p,
            "ssim": s,
            "gaussians": g,
            "scenes": n,
            "unavailable": un[0] if un else None,
        }
    return summary


def markdown(summary: dict) -> str:
    re_ = summary["realism"]
    size = ", ".join(f"{h}x{w}" for h, w in summary.get("size") or []) or "unknown"
    out = [
        f"# Procedural benchmark, test split ({summary['scenes']} scenes, {size}), T = 0",
        "",
        f"Generator version {summary.get('generator_version')}, brief fit steps "
        f"{summary.get('fit_steps')}, views {size} (height x width).",
        "",
    ]
    if summary.get("notes"):
        out += [summary["notes"], ""]
    out += [
        "## Realism of the simulated backbone",
        "",
        "| check | value | required |",
        "|---|---|---|",
        f"| dense at the source view, PSNR | {re_['source_psnr_dense']:.2f} dB "
        f"(min {re_['source_psnr_min']:.2f}) | >= 30 dB |",
        f"| random pruning r=0.5, PSNR lost at targets | {re_['random_drop_r0.5']:.2f} dB "
        f"(range {re_['random_drop_range_r0.5'][0]:.2f}-{re_['random_drop_range_r0.5'][1]:.2f}) "
        "| >= 0.7 dB (Flash3D: 1.18) |",
        f"| random pruning r=0.25, PSNR lost at targets | {re_['random_drop_r0.25']:.2f} dB "
        f"(range {re_['random_drop_range_r0.25'][0]:.2f}-"
        f"{re_['random_drop_range_r0.25'][1]:.2f}) | >= 1.5 dB (SHARP: 3.6) |",
        f"| dense at the target views, PSNR | {re_['target_psnr_dense']:.2f} dB "
        f"(range {re_['target_psnr_range'][0]:.2f}-{re_['target_psnr_range'][1]:.2f}) "
        "| ~20-27 dB |",
        "",
    ]
    f12 = summary.get("realism_first12")
    if f12 and f12["scenes"] < summary["scenes"]:
        out += [
            f"First {f12['scenes']} scenes (seeds 20000-20011): source "
            f"{f12['source_psnr_dense']:.2f}"
            f" dB (min {f12['source_psnr_min']:.2f}), targets {f12['target_psnr_dense']:.2f} dB, "
            f"random-pruning loss {f12['random_drop_r0.5']:.2f} dB at r=0.5 and "
            f"{f12['random_drop_r0.25']:.2f} dB at r=0.25.",
            "",
        ]
    d = summary["dense"]
    out += [
        "## Table 3: post-hoc pruning at r = 0.5, T = 0",
        "",
        "| method | PSNR | SSIM | #G (K) |",
        "|---|---|---|---|",
        f"| {LABELS['dense']} | {d['psnr']:.2f} | {d['ssim']:.4f} | {d['gaussians'] / 1e3:.2f} |",
    ]
    for name in TABLE3:
        m = summary["methods"].get(f"{name}@0.5")
        if m is None or m["psnr"] is None:
            reason = m["unavailable"] if m else "not run"
            out.append(f"| {LABELS[name]} | n/a | n/a | n/a ({reason}) |")
        else:
            out.append(
                f"| {LABELS[name]} | {m['psnr']:.2f} | {m['ssim']:.4f} | "
                f"{m['gaussians'] / 1e3:.2f} |"
            )
    out += [
        "",
        "## IM vs RM across keep ratios (T = 0)",
        "",
        "| r | IM PSNR | RM PSNR | IM - RM | IM SSIM | RM SSIM |",
        "|---|---|---|---|---|---|",
    ]
    for r in RATIOS:
        im, rm = summary["methods"].get(f"im@{r}"), summary["methods"].get(f"random@{r}")
        if im and rm and im["psnr"] is not None and rm["psnr"] is not None:
            out.append(
                f"| {r} | {im['psnr']:.2f} | {rm['psnr']:.2f} | {im['psnr'] - rm['psnr']:+.2f} "
                f"| {im['ssim']:.4f} | {rm['ssim']:.4f} |"
            )
    out += [
        "",
        f"Dense: {d['psnr']:.2f} dB. PSNR/SSIM at 4 target views per scene, 5% border crop.",
        "",
    ]
    if summary.get("findings"):
        out += ["## Findings", "", summary["findings"], ""]
    g, sec = summary.get("generation_s") or {}, summary.get("seconds") or {}
    out += ["## Timings (2 CPU cores shared with other jobs: wall times are upper bounds)", ""]
    if g.get("mean") is not None:
        out.append(
            f"- generation with the fit, per scene: mean {g['mean']:.1f} s, max {g['max']:.1f} s "
            f"(fit alone: mean {g['fit_mean']:.1f} s)"
        )
    if sec:
        out.append(
            f"- this benchmark's evaluation (all methods, all ratios): {sec['evaluate']:.0f} s"
        )
    for k, v in (summary.get("timings") or {}).items():
        out.append(f"- {k}: {v}")
    out.append("")
    return "\n".join(out)


def rd_plot(summary: dict, path: Path) -> None:
    """PSNR against keep ratio for IM and RM, dense as a star; drawn with OpenCV."""
    import cv2

    w, h, m = 640, 420, 60
    img = np.full((h, w, 3), 255, np.uint8)
    pts = {
        k: [
            (r, summary["methods"][f"{k}@{r}"]["psnr"])
            for r in RATIOS
            if summary["methods"].get(f"{k}@{r}", {}).get("psnr") is not None
        ]
        for k in ("im", "random")
    }
    dense = summary["dense"]["psnr"]
    ys = [p for v in pts.values() for _, p in v] + [dense]
    y0, y1 = np.floor(min(ys) - 0.5), np.ceil(max(ys) + 0.5)

    def xy(r, p):
        return (
            int(m + (r - 0.2) / 0.85 * (w - 2 * m)),
            int(h - m - (p - y0) / (y1 - y0) * (h - 2 * m)),
        )

    cv2.rectangle(img, (m, m), (w - m, h - m), (0, 0, 0), 1)
    for r in (0.25, 0.5, 0.75, 1.0):
        x, _ = xy(r, y0)
        cv2.putText(
            img, f"{r:g}", (x - 12, h - m + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1
        )
    for yv in np.arange(y0, y1 + 0.01, max(1.0, (y1 - y0) / 6)):
        _, y = xy(0.2, yv)
        cv2.putText(img, f"{yv:.0f}", (m - 35, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    colours = {"im": (40, 40, 220), "random": (200, 120, 30)}
    for k, v in pts.items():
        for a, b in zip(v, v[1:], strict=False):
            cv2.line(img, xy(*a), xy(*b), colours[k], 2, cv2.LINE_AA)
        for p in v:
            cv2.circle(img, xy(*p), 4, colours[k], -1, cv2.LINE_AA)
    sx, sy = xy(1.0, dense)
    star = np.array(
        [
            [
                sx + 10 * np.cos(a) * (1 if i % 2 == 0 else 0.45),
                sy - 10 * np.sin(a) * (1 if i % 2 == 0 else 0.45),
            ]
            for i, a in enumerate(np.pi / 2 + np.arange(10) * np.pi / 5)
        ],
        np.int32,
    )
    cv2.fillPoly(img, [star], (0, 0, 0), cv2.LINE_AA)
    cv2.putText(
        img,
        "PSNR (dB) vs keep ratio, T=0: IM (red), RM (blue), dense (star)",
        (m, m - 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
    )
    cv2.imwrite(str(path), img)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=30, help="test scenes (default 30)")
    ap.add_argument("--scenes", type=Path, default=Path.home() / ".cache" / "phgs" / "synth-test")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--fit-steps", type=int, default=DEFAULT_FIT_STEPS)
    ap.add_argument("--preset", default="flash3d")
    ap.add_argument("--timings", type=Path, help="JSON {label: text} of extra timings to report")
    ap.add_argument("--notes", help="a paragraph for the results file (e.g. a reduced size)")
    ap.add_argument("--stem", help="results file stem (default synth_<preset>_test<n>)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    dirs = ensure_scenes(args.scenes, args.n, args.fit_steps, args.preset)
    t_gen = time.perf_counter() - t0
    rows = []
    for i, d in enumerate(dirs):
        t = time.perf_counter()
        rows.append(evaluate_scene(d))
        log(
            f"evaluated {d.name} ({i + 1}/{len(dirs)}) in {time.perf_counter() - t:.1f} s: "
            f"dense {rows[-1]['dense']['psnr']:.2f} dB"
        )
    summary = summarise(rows, [scene_meta(d) for d in dirs])
    if args.timings:
        summary["timings"] = json.loads(args.timings.read_text())
    if args.notes:
        summary["notes"] = args.notes
    summary["seconds"] = {"generate": t_gen, "evaluate": time.perf_counter() - t0 - t_gen}
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.stem or f"synth_{args.preset}_test{args.n}"
    (args.out / f"{stem}.json").write_text(
        json.dumps({"summary": summary, "scenes": rows}, indent=2)
    )
    md = markdown(summary)
    (args.out / f"{stem}.md").write_text(md)
    rd_plot(summary, args.out / f"{stem}_rd.png")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
