"""Wall time of the README's example command on a cold and on a warm kernel cache.

Each cold run gets an empty ``NUMBA_CACHE_DIR`` (what a fresh install has: numba then
compiles every kernel the command uses), each warm run the cache the cold run before it
left. Prints the median and range of both and how often the one-line cold-cache notice
appeared on stderr (once per cold run, never on a warm one).

Usage::

    python benchmarks/bench_first_run.py --runs 3
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "room"
NOTICE = "compiling phgs's CPU kernels once"


def example_cmd(out: Path) -> list[str]:
    """The README's example command (``phgs compact ... --keep 0.25``), writing ``out``."""
    return [
        sys.executable, "-m", "phgs_cli", "compact", str(EXAMPLE / "dense.ply"),
        "--image", str(EXAMPLE / "source.png"), "--camera", str(EXAMPLE / "camera.json"),
        "--keep", "0.25", "-o", str(out), "--force",
    ]  # fmt: skip


def timed(cmd: list[str], cache: Path) -> tuple[float, int]:
    """Wall seconds and the number of cold-cache notices of one run."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    t = time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise SystemExit(f"bench_first_run: the example failed:\n{res.stderr[-2000:]}")
    return wall, res.stderr.count(NOTICE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    cold, warm, notices = [], [], {"cold": 0, "warm": 0}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.ply"
        for i in range(args.runs):
            cache = Path(tmp) / f"cache{i}"
            wall, n = timed(example_cmd(out), cache)
            cold.append(wall)
            notices["cold"] += n
            wall, n = timed(example_cmd(out), cache)
            warm.append(wall)
            notices["warm"] += n
    print(f"README example, {args.runs} runs each, {os.cpu_count()} CPUs")
    for name, walls in (("cold cache", cold), ("warm cache", warm)):
        print(
            f"{name}: {statistics.median(walls):.2f} s ({min(walls):.2f}-{max(walls):.2f}); "
            f"notice printed {notices[name.split()[0]]} times in {args.runs} runs"
        )


if __name__ == "__main__":
    main()
