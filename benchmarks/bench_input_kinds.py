"""Wall time of ``phgs compact`` for every kind of input, on the same Gaussians.

One scene (a folder with ``dense.ply``, ``source.png``, ``camera.json`` and ``targets/``, as
``phgs synth`` writes) is handed to ``compact`` in each way a user can hand a file over:

- ``image``: the photo and its camera (the single-view default, the reference);
- ``camera``: the camera without its photo;
- ``grid``: nothing (the per-pixel grid's camera is derived);
- ``orbit``: nothing, from a copy with the rows shuffled and the centres moved to the origin
  (an object: derived orbit cameras);
- ``views2``: a views file, the photo and one target photo with their cameras;
- ``cameras``: an INRIA ``cameras.json`` of the source and target cameras, without photos;
- ``cameras+images``: the same with ``--images`` (the photos, by ``img_name``).

Every kind works on the same number of Gaussians, so a kind's time over the ``image`` time of
the same round is its cost per Gaussian relative to the default. Whole processes, taking turns
(one warm-up round first); prints the median wall seconds and the paired median ratio.
``--in-process`` runs ``compact_file`` in this process instead (no start-up, warm caches) and
adds the median seconds of each stage and kernel span per kind.

Usage::

    python benchmarks/bench_input_kinds.py SCENE --keep 0.25 --runs 3 [--kinds image orbit]
    python benchmarks/bench_input_kinds.py SCENE --keep 0.25 --runs 3 --in-process
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_compact_time import run  # noqa: E402

KINDS = ("image", "camera", "grid", "orbit", "views2", "cameras", "cameras+images")


def _inria_entry(i: int, name: str, cam) -> dict:
    w2c = np.asarray(cam.world_to_camera, dtype=np.float64)
    rot = w2c[:3, :3].T  # camera-to-world
    return {"id": i, "img_name": name, "width": cam.width, "height": cam.height,
            "fx": cam.fx, "fy": cam.fy, "position": (-rot @ w2c[:3, 3]).tolist(),
            "rotation": rot.tolist()}  # fmt: skip


def prepare(scene: Path, tmp: Path) -> dict[str, list[str]]:
    """The ``compact`` arguments (after the input file) of every kind, with their files."""
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.ply import read_gaussians, write_gaussians

    dense, img, cam = scene / "dense.ply", scene / "source.png", scene / "camera.json"
    target = sorted((scene / "targets").glob("*.json"))
    views = tmp / "views.json"
    views.write_text(json.dumps([
        {"image": str(img), "camera": str(cam)},
        {"image": str(target[0].with_suffix(".png")), "camera": str(target[0])},
    ]))  # fmt: skip
    photos = tmp / "images"
    photos.mkdir()
    entries = [_inria_entry(0, "source", load_camera(cam))]
    shutil.copy(img, photos / "source.png")
    for i, t in enumerate(target, 1):
        entries.append(_inria_entry(i, t.stem, load_camera(t)))
        shutil.copy(t.with_suffix(".png"), photos / f"{t.stem}.png")
    (tmp / "cameras.json").write_text(json.dumps(entries))
    gs = read_gaussians(dense)
    order = np.random.default_rng(0).permutation(len(gs))
    obj = gs.subset(order)
    from dataclasses import replace

    obj = replace(obj, means=obj.means - np.median(obj.means, axis=0))
    write_gaussians(obj, tmp / "object.ply")
    d = str(dense)
    return {
        "image": [d, "--image", str(img), "--camera", str(cam)],
        "camera": [d, "--camera", str(cam)],
        "grid": [d],
        "orbit": [str(tmp / "object.ply")],
        "views2": [d, "--views", str(views)],
        "cameras": [d, "--cameras", str(tmp / "cameras.json")],
        "cameras+images": [d, "--cameras", str(tmp / "cameras.json"), "--images", str(photos)],
    }


def _sources(args: list[str]):
    """``compact``'s source-view flags as the library's SourceArgs."""
    from phgs_cli.views.sources import SourceArgs

    lists: dict[str, list[str]] = {"--image": [], "--camera": []}
    named = {"--views": "views", "--cameras": "camera_set", "--images": "images_dir"}
    kw = {}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        if flag in lists:
            lists[flag].append(value)
        else:
            kw[named[flag]] = Path(value)
    return SourceArgs.of(lists["--image"] or None, lists["--camera"] or None, **kw)


def in_process(given: dict[str, list[str]], kinds: list[str], keep: float, runs: int, tmp: str):
    """Per kind, the median of each run's stage and span seconds (one warm-up round first)."""
    from phgs_cli.options import CompactOptions, ReduceOptions
    from phgs_cli.pipeline import compact_file
    from phgs_cli.profiling import collect

    options = CompactOptions(reduce=ReduceOptions(keep=keep))
    rows: dict[str, list[dict[str, float]]] = {k: [] for k in kinds}
    for round_ in range(runs + 1):
        for k in kinds:
            with collect() as spans:
                rep = compact_file(given[k][0], None, options, sources=_sources(given[k][1:]),
                                   output=Path(tmp) / f"{k}.ply", force=True)  # fmt: skip
            if round_ == 0:
                continue
            row = {f"stage.{n}": v for n, v in rep["timings_s"].items()}
            for name, secs in spans.items():
                key = name.split(".view")[0]  # the views of one kind summed
                row[key] = row.get(key, 0.0) + sum(secs)
            rows[k].append(row)
    return {
        k: {n: statistics.median(r.get(n, 0.0) for r in rs) for n in rs[0]}
        for k, rs in rows.items()
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--keep", type=float, default=0.25)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--in-process", action="store_true", help="stages and spans, in-process")
    args = ap.parse_args()
    kinds = ["image", *[k for k in args.kinds if k != "image"]]
    with tempfile.TemporaryDirectory() as tmp:
        given = prepare(args.scene, Path(tmp))
        if args.in_process:
            report_in_process(args, in_process(given, kinds, args.keep, args.runs, tmp))
            return
        cmds = {
            k: [sys.executable, "-m", "phgs_cli", "compact", *given[k], "--keep", str(args.keep),
                "-o", f"{tmp}/{k}.ply", "--quiet", "--force"]
            for k in kinds
        }  # fmt: skip
        for cmd in cmds.values():
            run(cmd)  # warm-up
        walls: dict[str, list[float]] = {k: [] for k in kinds}
        for _ in range(args.runs):
            for k, cmd in cmds.items():
                walls[k].append(run(cmd)[0])
    print(f"{args.scene}, keep {args.keep}, {args.runs} alternated runs, {os.cpu_count()} CPUs")
    table = {}
    for k, w in walls.items():
        ratio = statistics.median(a / b for a, b in zip(w, walls["image"], strict=True))
        table[k] = {"wall_s": statistics.median(w), "range_s": [min(w), max(w)], "ratio": ratio}
        print(f"{k:>15}: {table[k]['wall_s']:6.2f} s ({min(w):.2f}-{max(w):.2f}), "
              f"{ratio:.2f}x the image default (paired median)")  # fmt: skip
    if args.json:
        args.json.write_text(
            json.dumps(
                {"scene": str(args.scene), "keep": args.keep, "runs": args.runs, "kinds": table},
                indent=1,
            )
            + "\n"
        )


def report_in_process(args, table: dict[str, dict[str, float]]) -> None:
    """Print (and with ``--json`` write) the in-process table: totals, then every span."""
    base = table["image"]["stage.total"]
    print(f"{args.scene}, keep {args.keep}, median of {args.runs} in-process runs after a "
          f"warm-up, {os.cpu_count()} CPUs")  # fmt: skip
    names = sorted({n for r in table.values() for n in r}, key=lambda n: -table["image"].get(n, 0))
    print("| span | " + " | ".join(table) + " |")
    print("|---|" + "---|" * len(table))
    print("| total / image | " + " | ".join(
        f"{r['stage.total'] / base:.2f}x" for r in table.values()) + " |")  # fmt: skip
    for n in names:
        if max(r.get(n, 0.0) for r in table.values()) >= 0.01:
            print(f"| {n} | " + " | ".join(f"{r.get(n, 0.0):.2f}" for r in table.values()) + " |")
    if args.json:
        doc = {"scene": str(args.scene), "keep": args.keep, "runs": args.runs, "in_process": table}
        args.json.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
