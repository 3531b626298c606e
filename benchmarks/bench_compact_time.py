"""Wall time and peak memory of ``phgs compact`` beside ``splat-transform -d``, alternated.

Each run is a whole process (start-up, reading, reduction, writing), phgs and
splat-transform 3.10.2 taking turns on the same file so that both see the same machine
state; one warm-up run of each first (numba's compile cache, node's module cache, and
Python's bytecode of the checkout: the children run without ``PYTHONDONTWRITEBYTECODE``, as
an installed package runs from the bytecode pip compiles when it installs it). Prints
the median and range of wall seconds and peak RSS per command and the median of the paired
ratios phgs / splat-transform.

``--profile`` instead runs ``compact_file`` in this process (after one warm-up run, so
numba's compile and cache loading are left out) and prints the median seconds of every
stage (the report's ``timings_s``) and of every kernel span inside them
(:mod:`phgs_cli.profiling`: k-NN, merge costs, matching and merging per pass; the fit's
dense target renders, forward and backward per view, Adam, the visibility pass), for each
scene and keep ratio; ``--out`` writes the table as Markdown and JSON.

Usage::

    python benchmarks/bench_compact_time.py SCENE_DIR --keep 0.5 --runs 5 --cache /work/st \\
        [--config "merge-only=--fit-steps 0"] [--tree before=../before-checkout] [--no-peer] \\
        [--args "--fit-steps 0"]
    python benchmarks/bench_compact_time.py SCENE_DIR [SCENE_DIR ...] --profile \\
        --keep 0.1 0.25 0.5 --runs 3 --out benchmarks/results/profile_compact
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_peers import DEFAULT_CACHE, phgs_cmd, splat_transform  # noqa: E402


def run(cmd: list[str], cwd: Path | None = None) -> tuple[float, float, float]:
    """Wall seconds, peak RSS (MB) and CPU seconds (user + system, all its threads) of one
    child process started in ``cwd``.

    This VM's wall times drift by tens of percent between minutes; the CPU seconds of the
    same work drift less, so two phgs trees are compared on both.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    t = time.perf_counter()
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=cwd, env=env
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime


def profile_once(scene: Path, keep: float, out: Path, fields: dict) -> dict[str, float]:
    """Stage and kernel seconds of one in-process ``compact_file`` run; ``fields`` maps
    dotted CompactOptions paths (``fit.iterations``) to values."""
    from contextlib import nullcontext

    from phgs_cli.options import CompactOptions, ReduceOptions, replace_field
    from phgs_cli.pipeline import compact_file

    try:
        from phgs_cli.profiling import collect
    except ImportError:  # a tree from before the kernel spans: stages only

        def collect():
            return nullcontext({})

    options = CompactOptions(reduce=ReduceOptions(keep=keep))
    for path, value in fields.items():
        options = replace_field(options, path, value)
    with collect() as spans:
        rep = compact_file(
            scene / "dense.ply", scene / "source.png", options,
            camera_path=scene / "camera.json", output=out, force=True,
        )  # fmt: skip
    row = {f"stage.{k}": v for k, v in rep["timings_s"].items()}
    for name, secs in spans.items():
        row[name] = sum(secs)
        row[f"{name} (calls)"] = len(secs)
    row["gaussians"] = rep["gaussians_before"]
    return row


def profile(args) -> None:
    """The per-stage, per-kernel table of ``--profile``."""
    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "p.ply"
        for scene in args.scene:
            for keep in args.keep:
                extra = {}
                for o in args.option:
                    name, _, value = o.partition("=")
                    extra[name] = json.loads(value)
                profile_once(scene, keep, out, extra)  # warm-up: compile, caches
                runs = [profile_once(scene, keep, out, extra) for _ in range(args.runs)]
                key = f"{scene.parent.name}/{scene.name} r={keep:g}"
                rows[key] = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in runs[0]}
                print(f"{key}: total {rows[key]['stage.total']:.2f} s", file=sys.stderr)
    names = sorted({k for r in rows.values() for k in r if not k.endswith("(calls)")})
    names = [n for n in names if n.startswith("stage.")] + [
        n for n in names if not n.startswith("stage.") and n != "gaussians"
    ]
    head = f"median of {args.runs} in-process runs after a warm-up, {os.cpu_count()} CPUs"
    lines = [f"# compact profile ({head})", "", "| span | " + " | ".join(rows) + " |"]
    lines.append("|---|" + "---|" * len(rows))
    lines.append(
        "| Gaussians | " + " | ".join(f"{r['gaussians']:.0f}" for r in rows.values()) + " |"
    )
    for n in names:
        cells = []
        for r in rows.values():
            calls = r.get(f"{n} (calls)")
            cell = f"{r.get(n, 0.0):.3f}"
            cells.append(cell if not calls or calls == 1 else f"{cell} ({calls:.0f}x)")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.with_suffix(".md").write_text(
            text
            + f"\nCommand: `python benchmarks/{Path(__file__).name} {shlex.join(sys.argv[1:])}`\n"
        )
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "scene", type=Path, nargs="+", help="folder with dense.ply, source.png, camera.json"
    )
    ap.add_argument("--keep", type=float, nargs="+", default=[0.5])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--config", action="append", default=[], metavar="NAME=ARGS")
    ap.add_argument(
        "--tree", action="append", default=[], metavar="NAME=DIR",
        help="also the defaults run from another checkout (python -m phgs_cli imports DIR's)",
    )  # fmt: skip
    ap.add_argument(
        "--no-peer", action="store_true",
        help="phgs's configurations and trees only (more runs in the same time)",
    )  # fmt: skip
    ap.add_argument(
        "--args", default="", metavar="ARGS",
        help="extra arguments for every phgs command, the trees' too (e.g. '--fit-steps 0')",
    )  # fmt: skip
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    ap.add_argument("--profile", action="store_true", help="stage and kernel table, in-process")
    ap.add_argument(
        "--option", action="append", default=[], metavar="FIELD=JSON",
        help="--profile: a CompactOptions field by its dotted path, e.g. fit.iterations=0",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, help="--profile: output prefix (.md, .json)")
    args = ap.parse_args()
    if args.profile:
        profile(args)
        return
    if len(args.scene) != 1 or len(args.keep) != 1:
        raise SystemExit("bench_compact_time: one scene and one --keep without --profile")
    args.scene, args.keep = args.scene[0].resolve(), args.keep[0]
    st = None if args.no_peer else splat_transform(args.cache)
    with tempfile.TemporaryDirectory() as tmp:
        pct = f"{round(args.keep * 100, 4):g}%"
        dense = str(args.scene / "dense.ply")
        here = Path.cwd()
        common = shlex.split(args.args)
        cmds = {"phgs": (phgs_cmd(args.scene, args.keep, Path(tmp) / "p.ply", common), here)}
        for c in args.config:
            name, _, extra = c.partition("=")
            out = Path(tmp) / f"{name}.ply"
            cmds[name] = (phgs_cmd(args.scene, args.keep, out, common + shlex.split(extra)), here)
        for t in args.tree:
            name, _, folder = t.partition("=")
            out = Path(tmp) / f"{name}.ply"
            cmds[name] = (phgs_cmd(args.scene, args.keep, out, common), Path(folder).resolve())
        if st is not None:
            st_cmd = [*st, "-g", "cpu", "-q", "-w", dense, "-d", pct, f"{tmp}/s.ply"]
            cmds["splat-transform"] = (st_cmd, here)
        for cmd, cwd in cmds.values():
            run(cmd, cwd)  # warm-up
        got: dict[str, list[tuple[float, float, float]]] = {k: [] for k in cmds}
        for _ in range(args.runs):
            for name, (cmd, cwd) in cmds.items():
                got[name].append(run(cmd, cwd))
    base = "splat-transform" if st is not None else "phgs"
    base_walls = [w for w, _, _ in got[base]]
    phgs_cpu = [c for _, _, c in got["phgs"]]
    print(f"{args.scene}, keep {args.keep}, {args.runs} alternated runs, {os.cpu_count()} CPUs")
    for name, rows in got.items():
        walls, rss, cpu = ([r[i] for r in rows] for i in range(3))
        line = (
            f"{name:>16}: {statistics.median(walls):6.2f} s ({min(walls):.2f}-{max(walls):.2f}),"
            f" peak {statistics.median(rss):6.0f} MB, cpu {statistics.median(cpu):6.2f} s"
        )
        if name != base:
            ratios = [w / s for w, s in zip(walls, base_walls, strict=True)]
            line += f", {statistics.median(ratios):.2f}x {base}'s time (paired median)"
        if name not in ("phgs", "splat-transform"):
            ratios = [c / p for c, p in zip(cpu, phgs_cpu, strict=True)]
            line += f", {statistics.median(ratios):.2f}x phgs's cpu"
        print(line)


if __name__ == "__main__":
    main()
