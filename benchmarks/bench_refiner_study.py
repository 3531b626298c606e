"""Several refiners on the same test scenes: ablations and krMix vs ratio-specific models.

Every model refines the same IM-pruned sets (seed 0) of every scene at its keep ratios
(``NAME=WEIGHTS@0.25,0.5``; default all); PSNR at the target views (5% border crop) after
T = 4 steps (``--all-steps``: after each of T = 1..4). T = 0 (pruning only) is computed once
per scene and ratio. Each model is compared with the first one named: the mean
per-scene PSNR difference at T = 4 and its standard error over scenes, so a difference can be
told from scene-to-scene noise. Per-scene rows are appended to ``OUT.jsonl`` as they finish and
a rerun skips the scenes already there (long runs resume).

``--baseline NAME=RESULTS.json`` takes a model's per-scene figures from an earlier run instead
of refining again (a ``bench_refiner.py`` or an all-steps study JSON); the baseline becomes the
first model, and every scene's dense and T = 0 PSNR must equal the stored ones (the scenes and
the pruning are deterministic), so a difference is never between different scenes.

Usage::

    python benchmarks/bench_refiner_study.py --scenes DIR --n 30 \\
        --model full=abl/full.safetensors --model no-error=abl/noerr.safetensors@0.25,0.5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from bench_refiner import STEPS, refined_sets  # benchmarks/ is on sys.path

from phgs_cli.evaluate import evaluate_gaussians
from phgs_cli.io.ply import read_gaussians
from phgs_cli.io.scene import load_source, load_targets, scenes_of
from phgs_cli.raster import default_eps2d
from phgs_cli.reduce.prune import prune
from phgs_cli.reduce.scores import ScoreContext
from phgs_cli.refine import load_refiner


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def all_ratios(model_ratios: dict) -> list[float]:
    return sorted({r for rs in model_ratios.values() for r in rs})


def baseline_rows(spec: str) -> tuple[str, dict, dict[str, dict]]:
    """``NAME=RESULTS.json[:MODEL]`` -> name, meta, per-scene rows holding ``NAME@r`` (T=1..4).

    Reads ``bench_refiner.py`` results (keys ``im@r@Tt``) or a study run made with
    ``--all-steps`` (keys ``MODEL@r``; the first model unless ``:MODEL`` names one).
    """
    name, _, rest = spec.partition("=")
    path, _, which = rest.partition(":")
    doc = json.loads(Path(path).read_text())
    src = which or next(iter(doc["meta"]))
    # A study stores its baseline's rows too, at ratios the named model may not have run.
    own = doc.get("ratios", {}).get(src)
    steps = doc["meta"].get("steps") or doc["meta"].get(src, {}).get("steps", "?")
    rows = {}
    for sc in doc["scenes"]:
        dense = sc["dense"]["psnr"] if isinstance(sc["dense"], dict) else sc["dense"]
        row = {"scene": sc["scene"], "dense": dense}
        for key, val in sc.items():
            if key.startswith("im@") and key.endswith("@T0"):
                r = float(key.split("@")[1])
                row[f"T0@{r}"] = val["psnr"]
                row[f"{name}@{r}"] = [sc[f"im@{r}@T{t}"]["psnr"] for t in range(1, STEPS + 1)]
            elif key.startswith("T0@"):
                r = float(key[3:])
                if own is not None and r not in own:
                    continue
                if len(sc.get(f"{src}@{r}", [])) != STEPS:
                    raise SystemExit(f"{path}: needs {src}@{r} after each of T=1..{STEPS}")
                row[key] = val
                row[f"{name}@{r}"] = sc[f"{src}@{r}"]
        rows[sc["scene"]] = row
    return name, {"path": path, "steps": steps}, rows


def check_baseline(row: dict, base: dict, tol: float = 1e-6) -> None:
    """Refuse to pair a scene whose dense or T = 0 PSNR differs from the baseline's."""
    for key in ("dense", *(k for k in row if k.startswith("T0@"))):
        if key not in base or abs(row[key] - base[key]) > tol:
            raise SystemExit(
                f"{row['scene']}: {key} is {row[key]:.6f} here but "
                f"{base.get(key, float('nan')):.6f} in the baseline: not the same scenes"
            )


def evaluate_scene(d: Path, models: dict, model_ratios: dict, all_steps: bool) -> dict:
    gs = read_gaussians(d / "dense.ply")
    src = load_source(d)
    views = load_targets(d)
    eps2d = default_eps2d(gs)
    row = {"scene": d.name, "dense": evaluate_gaussians(gs, views, with_lpips=False)["psnr"]}
    ctx = ScoreContext(gs, src.camera, src.image)
    for r in all_ratios(model_ratios):
        kept = prune(gs, src.image, src.camera, r, ctx=ctx)
        row[f"T0@{r}"] = evaluate_gaussians(kept, views, with_lpips=False)["psnr"]
        for name, model in models.items():
            if r not in model_ratios[name]:
                continue
            sets = refined_sets(model, kept, src, eps2d)[1:]
            sets = sets if all_steps else sets[-1:]
            psnrs = [evaluate_gaussians(s, views, with_lpips=False)["psnr"] for s in sets]
            row[f"{name}@{r}"] = psnrs
    return row


def markdown(rows: list[dict], model_ratios: dict, meta: dict, all_steps: bool) -> str:
    n = len(rows)
    dense = np.mean([r["dense"] for r in rows])
    lines = [
        f"# Refiner study on the test split ({n} scenes)",
        "",
        "IM pruning (seed 0), PSNR at the target views with the 5% border crop; "
        f"dense {dense:.2f} dB.",
        "",
        "| model | steps | r | T=0 | "
        + ("T=1 | T=2 | T=3 | " if all_steps else "")
        + f"T={STEPS} | T={STEPS} - T=0 |",
        "|---|---|---|---|---|---|" + ("---|" * 3 if all_steps else ""),
    ]
    names = list(model_ratios)
    ratios = all_ratios(model_ratios)
    for name in names:
        for r in model_ratios[name]:
            t0 = np.mean([row[f"T0@{r}"] for row in rows])
            ts = np.mean([row[f"{name}@{r}"] for row in rows], axis=0)
            lines.append(
                f"| {name} | {meta[name]['steps']} | {r} | {t0:.2f} | "
                + " | ".join(f"{v:.2f}" for v in ts)
                + f" | {ts[-1] - t0:+.2f} |"
            )
    ref = names[0]
    lines += [
        "",
        f"Paired difference to `{ref}` at T={STEPS} (mean over scenes +- standard error):",
        "",
        "| model | " + " | ".join(f"r={r}" for r in ratios) + " |",
        "|---|" + "---|" * len(ratios),
    ]
    for name in names[1:]:
        cells = []
        for r in ratios:
            if r not in model_ratios[name] or r not in model_ratios[ref]:
                cells.append("-")
                continue
            d = np.array([row[f"{name}@{r}"][-1] - row[f"{ref}@{r}"][-1] for row in rows])
            cells.append(f"{d.mean():+.2f} +- {d.std(ddof=1) / np.sqrt(len(d)):.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Weights:", ""]
    lines += [f"- `{name}`: `{meta[name]['path']}`" for name in names]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", required=True, type=Path)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--model", action="append", required=True, help="NAME=WEIGHTS[@R1,R2] (repeat)")
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.25, 0.5, 0.75])
    ap.add_argument("--all-steps", action="store_true", help="also T = 1..3 (slower)")
    ap.add_argument("--baseline", help="NAME=RESULTS.json[:MODEL]: a stored run, compared first")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "study")
    args = ap.parse_args(argv)
    models, meta, model_ratios = {}, {}, {}
    base_name, base = None, {}
    if args.baseline:
        base_name, meta[base_name], base = baseline_rows(args.baseline)
    for spec in args.model:
        name, _, rest = spec.partition("=")
        path, _, rs = rest.partition("@")
        model_ratios[name] = [float(r) for r in rs.split(",")] if rs else list(args.ratios)
        models[name], m = load_refiner(path)
        meta[name] = {"path": path, "steps": m.get("steps"), "config": m.get("config")}
    if base_name:
        # compared at the ratios the stored run and the models here have in common
        stored = {float(k[3:]) for row in base.values() for k in row if k.startswith("T0@")}
        model_ratios = {base_name: sorted(stored & set(all_ratios(model_ratios))), **model_ratios}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    partial = args.out.with_suffix(".jsonl")
    done = {}
    if partial.exists():
        for line in partial.read_text().splitlines():
            row = json.loads(line)
            if all(
                f"{k}@{r}" in row for k, rs in model_ratios.items() if k != base_name for r in rs
            ):
                done[row["scene"]] = row
    rows = []
    with open(partial, "a") as fh:
        dirs = scenes_of(args.scenes)[: args.n]
        for i, d in enumerate(dirs):
            if base_name and d.name not in base:
                raise SystemExit(f"{d.name}: not in the baseline {args.baseline}")
            if d.name in done:
                rows.append(done[d.name])
            else:
                t = time.perf_counter()
                fresh = {k: v for k, v in model_ratios.items() if k != base_name}
                rows.append(evaluate_scene(d, models, fresh, args.all_steps))
                fh.write(json.dumps(rows[-1]) + "\n")
                fh.flush()
                log(f"[{i + 1}/{len(dirs)}] {d.name} in {time.perf_counter() - t:.1f} s")
            if base_name:
                check_baseline(rows[-1], base[d.name])
                stored = {
                    k: v if args.all_steps or not k.startswith(f"{base_name}@") else v[-1:]
                    for k, v in base[d.name].items()
                }
                rows[-1] = {**stored, **rows[-1]}
    md = markdown(rows, model_ratios, meta, args.all_steps)
    print(md)
    args.out.with_suffix(".md").write_text(md)
    args.out.with_suffix(".json").write_text(
        json.dumps(
            {"meta": meta, "ratios": model_ratios, "all_steps": args.all_steps, "scenes": rows},
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
