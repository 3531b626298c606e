"""Wall time and peak memory of ``phgs compact`` beside ``splat-transform -d``, alternated.

Each run is a whole process (start-up, reading, reduction, writing), phgs and
splat-transform 3.10.2 taking turns on the same file so that both see the same machine
state; one warm-up run of each first (numba's compile cache, node's module cache). Prints
the median and range of wall seconds and peak RSS per command and the median of the paired
ratios phgs / splat-transform.

Usage::

    python benchmarks/bench_compact_time.py SCENE_DIR --keep 0.5 --runs 5 --cache /work/st \\
        [--config "merge-only=--fit-steps 0"]
"""

from __future__ import annotations

import argparse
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


def run(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one child process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path, help="folder with dense.ply, source.png, camera.json")
    ap.add_argument("--keep", type=float, default=0.5)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--config", action="append", default=[], metavar="NAME=ARGS")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="npm install folder")
    args = ap.parse_args()
    st = splat_transform(args.cache)
    with tempfile.TemporaryDirectory() as tmp:
        pct = f"{round(args.keep * 100, 4):g}%"
        dense = str(args.scene / "dense.ply")
        cmds = {"phgs": phgs_cmd(args.scene, args.keep, Path(tmp) / "p.ply", [])}
        for c in args.config:
            name, _, extra = c.partition("=")
            out = Path(tmp) / f"{name}.ply"
            cmds[name] = phgs_cmd(args.scene, args.keep, out, shlex.split(extra))
        cmds["splat-transform"] = [*st, "-g", "cpu", "-q", "-w", dense, "-d", pct, f"{tmp}/s.ply"]
        for cmd in cmds.values():
            run(cmd)  # warm-up
        got: dict[str, list[tuple[float, float]]] = {k: [] for k in cmds}
        for _ in range(args.runs):
            for name, cmd in cmds.items():
                got[name].append(run(cmd))
    st_walls = [w for w, _ in got["splat-transform"]]
    print(f"{args.scene}, keep {args.keep}, {args.runs} alternated runs, {os.cpu_count()} CPUs")
    for name, rows in got.items():
        walls, rss = [w for w, _ in rows], [m for _, m in rows]
        line = (
            f"{name:>16}: {statistics.median(walls):6.2f} s ({min(walls):.2f}-{max(walls):.2f}),"
            f" peak {statistics.median(rss):6.0f} MB"
        )
        if name != "splat-transform":
            ratios = [w / s for w, s in zip(walls, st_walls, strict=True)]
            line += f", {statistics.median(ratios):.2f}x splat-transform's time (paired median)"
        print(line)


if __name__ == "__main__":
    main()
