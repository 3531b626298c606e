"""Rows per minute of ``phgs compact --manifest``: sequential, ``--workers 1``, ``--workers 2``.

Each run is a whole ``python -m phgs_cli compact --manifest`` process (cluster start-up and
worker warm-up included) over ``--rows`` Flash3D-size rows (286,720 Gaussians): the scenes
of ``--flash3d`` (made by ``phgs synth DIR --split test --scenes 2``) reused with distinct
outputs. Prints, for the merge alone (``-T 0 --fit-steps 0``) and the defaults (merge +
fit), per mode, the median rows per minute over ``--runs`` (with min and max: the machine
may be shared), the speed-up over sequential (also run with one numba/torch thread, the
setting of a ``--workers 2`` worker on 2 cores), the median seconds a row spends in
``compact_file`` (from ``--results``) and the overhead per row:
``(wall * processes - sum of row seconds) / rows``, the process time spent outside rows.
Then Dask's own cost per task (no-op tasks on a 2-worker LocalCluster), one SHARP-size row
(1,179,648 Gaussians, ``--sharp`` made by ``phgs synth DIR --preset sharp --split test``) on
a 1-thread worker, and from those an estimate for 10,000 SHARP files on 10 such machines.

Usage: nice -n 10 python benchmarks/bench_batch.py --flash3d DIR --sharp DIR [--runs 3]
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

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's phgs_cli, as the timed processes (cwd ROOT) use
MODES = {"sequential": [], "--workers 1": ["--workers", "1"], "--workers 2": ["--workers", "2"],
         "seq. 1 thread": []}  # fmt: skip
ONE_THREAD = {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
# The reduction alone (no refiner, no fit): the cheapest row, where per-row overhead shows most.
MERGE_ONLY = ["-T", "0", "--fit-steps", "0"]


def scenes_of(folder: Path) -> list[Path]:
    doc = json.loads((folder / "manifest.json").read_text())
    return [folder / s for s in doc["scenes"]]


def write_manifest(path: Path, scenes: list[Path], rows: int, outdir: Path) -> Path:
    lines = ["ply,image,camera,output"]
    for k in range(rows):
        s = scenes[k % len(scenes)]
        lines.append(f"{s}/dense.ply,{s}/source.png,{s}/camera.json,{outdir}/r{k:03d}.ply")
    path.write_text("\n".join(lines) + "\n")
    return path


def run_batch(scenes, rows, mode: list[str], steps: list[str], work: Path, env=None) -> dict:
    """One whole CLI run in a fresh output folder; wall time and the rows' own seconds."""
    outdir = Path(tempfile.mkdtemp(dir=work))
    manifest = write_manifest(outdir / "m.csv", scenes, rows, outdir)
    results = outdir / "results.jsonl"
    cmd = [sys.executable, "-m", "phgs_cli", "compact", "--manifest", str(manifest),
           "--keep", "0.5", *steps, *mode, "--results", str(results), "-q"]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t0
    lines = [json.loads(ln) for ln in results.read_text().splitlines()]
    assert len(lines) == rows and all(ln["status"] == "ok" for ln in lines), lines
    for p in outdir.iterdir():
        p.unlink()
    outdir.rmdir()
    # From the first row's start to the last row's end: the rate once the workers are up.
    span = max(ln["started"] + ln["seconds"] for ln in lines) - min(ln["started"] for ln in lines)
    return {"wall": wall, "span": span, "row_seconds": [ln["seconds"] for ln in lines],
            "row_cpu": [ln["cpu_seconds"] for ln in lines],
            "steps": lines[0]["report"]["refine_steps"]}  # fmt: skip


def dask_task_overhead(n_tasks: int = 400) -> dict:
    """Seconds per no-op task on a 2-worker LocalCluster: amortised and one round trip."""
    from phgs_cli.batch.cluster import local_client

    with local_client(2) as client:
        client.gather(client.map(_noop, range(20), pure=False))  # connections warm
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(n_tasks), pure=False))
        amortised = (time.perf_counter() - t0) / n_tasks
        trips = []
        for i in range(20):
            t0 = time.perf_counter()
            client.submit(_noop, i, pure=False).result()
            trips.append(time.perf_counter() - t0)
    return {"amortised_s": amortised, "round_trip_s": statistics.median(trips)}


def _noop(x):
    return x


def fmt_runs(values: list[float]) -> str:
    return f"{statistics.median(values):6.1f} (min {min(values):.1f}, max {max(values):.1f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flash3d", type=Path, required=True)
    ap.add_argument("--sharp", type=Path, required=True)
    ap.add_argument("--rows", type=int, default=16)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--runs-default", type=int, default=1, help="Runs of the defaults.")
    ap.add_argument("--json", type=Path, help="Also write the figures here.")
    args = ap.parse_args()
    flash = scenes_of(args.flash3d)
    work = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    doc: dict = {"rows": args.rows, "cores": len(os.sched_getaffinity(0)),
                 "load_before": os.getloadavg()}  # fmt: skip
    print(f"{args.rows} Flash3D-size rows, keep 0.5, {doc['cores']} cores; load average "
          f"{doc['load_before'][0]:.1f} at the start (other jobs share the machine)")  # fmt: skip
    for label, steps, runs in (("merge only", MERGE_ONLY, args.runs),
                               ("defaults", [], args.runs_default)):  # fmt: skip
        doc[label] = {}
        for mode, flags in MODES.items():
            env = ONE_THREAD if mode == "seq. 1 thread" else None
            got = [run_batch(flash, args.rows, flags, steps, work, env) for _ in range(runs)]
            procs = 1 if not flags else int(flags[1])
            rpm = [args.rows * 60 / g["wall"] for g in got]
            steady = [args.rows * 60 / g["span"] for g in got]
            row_s = statistics.median(s for g in got for s in g["row_seconds"])
            row_cpu = statistics.median(s for g in got for s in g["row_cpu"])
            over = statistics.median(
                (g["wall"] * procs - sum(g["row_seconds"])) / args.rows for g in got
            )
            doc[label][mode] = {
                "rows_per_min": rpm,
                "steady_rows_per_min": steady,
                "row_s": row_s,
                "row_cpu_s": row_cpu,
                "overhead_per_row_s": over,
                "walls": [g["wall"] for g in got],
                "steps": got[0]["steps"],
            }
        seq = statistics.median(doc[label]["sequential"]["rows_per_min"])
        seq_steady = statistics.median(doc[label]["sequential"]["steady_rows_per_min"])
        print(f"\n{label} ({' '.join(steps) or 'merge + fit'}), {runs} run(s) each; "
              "whole process, then from the first row's start to the last row's end:")  # fmt: skip
        print(f"  {'mode':<12} {'rows/min, median (min, max)':<32} speed-up  "
              f"{'steady rows/min':<32} speed-up  row s  row CPU s  overhead/row s")  # fmt: skip
        for mode, d in doc[label].items():
            up = statistics.median(d["rows_per_min"]) / seq
            up_steady = statistics.median(d["steady_rows_per_min"]) / seq_steady
            cols = [
                f"{mode:<12}",
                f"{fmt_runs(d['rows_per_min']):<32} {up:6.2f}x ",
                f"{fmt_runs(d['steady_rows_per_min']):<32} {up_steady:6.2f}x ",
                f"{d['row_s']:5.2f}  {d['row_cpu_s']:9.2f}  {d['overhead_per_row_s']:6.2f}",
            ]
            print("  " + " ".join(cols))
    ovh = dask_task_overhead()
    doc["dask_task"] = ovh
    print(f"\nDask per task (no-op, 2 workers): {ovh['amortised_s'] * 1e3:.1f} ms amortised, "
          f"{ovh['round_trip_s'] * 1e3:.1f} ms one submit-and-wait")  # fmt: skip
    sharp = scenes_of(args.sharp)
    doc["sharp"] = {}
    for label, steps in (("merge only", MERGE_ONLY), ("defaults", [])):
        # Two rows on two 1-thread workers: a SHARP row as one worker of a cluster runs it.
        got = run_batch(sharp, 2, ["--workers", "2"], steps, work)
        doc["sharp"][label] = {"row_s": statistics.median(got["row_seconds"]),
                               "row_cpu_s": statistics.median(got["row_cpu"]),
                               "steps": got["steps"]}  # fmt: skip
        print(f"SHARP-size row, 1 thread, {label}: "
              f"{doc['sharp'][label]['row_s']:.1f} s wall, "
              f"{doc['sharp'][label]['row_cpu_s']:.1f} s CPU")  # fmt: skip
    print(
        "\n10,000 SHARP files on 10 machines like this one (2 cores, 2 one-thread workers each),"
        "\nfrom the wall time measured here (shared machine) and from the CPU time (idle cores):"
    )
    for label, d in doc["sharp"].items():
        for basis, row_s in (("wall", d["row_s"]), ("CPU", d["row_cpu_s"])):
            per_row = row_s + ovh["round_trip_s"]
            hours = 10_000 * per_row / (10 * 2) / 3600
            print(f"  {label}, {basis:>4}: {per_row:5.1f} s a row per worker -> {hours:5.1f} h "
                  f"({10_000 / hours / 60:4.0f} rows/min over the cluster)")  # fmt: skip
    doc["load_after"] = os.getloadavg()
    print(f"\nload average {doc['load_after'][0]:.1f} at the end")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    os.rmdir(work)


if __name__ == "__main__":
    main()
