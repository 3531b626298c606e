"""Thousands of PLY mutants through the real CLI entry, with time and memory limits.

Each mutant of a small INRIA, Flash3D, SHARP or ASCII seed file (tests/ply_mutants.py) goes
through ``phgs stats --json`` and ``phgs compact -T 0 --keep 0.5``. A process per mutant
would pay ~1 s of imports; instead this process imports phgs and the CLI once and forks a
child per run: the child sets RLIMIT_AS, sends stdout to /dev/null and stderr to a file,
calls ``phgs_cli.cli.main(argv)`` and exits with a code that classifies the run; the parent
kills it after ``--timeout`` seconds.

Outcomes:
  valid            exit 0 on a file that is valid (or was changed in an undetectable way)
  refused          exit 1 or 2 with exactly one stderr line ``phgs: ...``
  traceback        any other exception, or a refusal that is not one clean line
  hang             killed after the timeout
  crash            killed by a signal (segfault, bus error)
  memory           MemoryError under the address-space limit
  accepted-corrupt exit 0 on a mutant a reader can always detect (a count, a truncation,
                   a structural header line, a binary size change) whose values differ
                   from the seed's
  input-changed    the input file's bytes changed during the run
  non-finite       exit 0 but the output holds NaN / Inf or a scale that overflows float32
  wrong-count      exit 0 but the output does not hold floor(r * N) Gaussians (N: the valid
                   ones under --drop-invalid)

``--kind header`` (the default) mutates the files' bytes (tests/ply_mutants.py ``mutate``);
``--kind geometry`` writes valid files with degenerate values instead (``degenerate``: one
centre for all, every value -0.0, identical Gaussians, a few shared centres, log-scales
whose exp overflows or underflows, denormals, extreme rotations and opacities, everything
behind the camera or on its plane, huge means and SH, centres only denormals apart; a
quarter on the seed tiled to 12,000 Gaussians, where a cost per pass shows), each
through ``stats``, ``compact`` with a short fit and ``compact --drop-invalid``, and every
exit-0 compact output is checked finite and of the exact count. A run past ``--timeout``
counts as a hang.

``--checkpoint FILE`` saves the counts every 25 mutants and resumes from them (a killed
run goes on where it stopped; ``--hours`` stops a run cleanly after that much wall time).

Usage (from the repository root, PYTHONPATH so that a checkout's code is what runs):
    PYTHONPATH=. nice -n 10 python benchmarks/fuzz_cli.py --mutants 5000 [--seed 0]
        [--timeout 20] [--save DIR] [--kind header|geometry] [--checkpoint FILE]
        [--hours H]
"""

from __future__ import annotations

import os

# Before numpy: BLAS threads in the parent would be copied, stopped, into every child.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import random  # noqa: E402
import resource  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from bench_io import grid_scene  # noqa: E402 - benchmarks/ is on sys.path
from ply_mutants import degenerate, mutate  # noqa: E402

import phgs_cli.cli.compact  # noqa: E402, F401 - imported once, before the forks
import phgs_cli.cli.stats  # noqa: E402, F401
import phgs_cli.pipeline  # noqa: E402, F401
import phgs_cli.stats  # noqa: E402, F401
from phgs_cli.cli import main as phgs_main  # noqa: E402
from phgs_cli.cli.app import app  # noqa: E402
from phgs_cli.io.camera import Camera, save_camera  # noqa: E402
from phgs_cli.io.image import save_image  # noqa: E402
from phgs_cli.io.ply import read_gaussians, write_gaussians  # noqa: E402
from phgs_cli.io.ply.sharp import sharp_header  # noqa: E402
from phgs_cli.reduce.sampling import keep_count  # noqa: E402

CORRUPT, TRACEBACK, OOM, NONFINITE, WRONG_COUNT = 100, 101, 102, 103, 104
OUTCOMES = ["valid", "refused", "traceback", "hang", "crash", "memory", "accepted-corrupt",
            "input-changed", "non-finite", "wrong-count"]  # fmt: skip
KEEP = 0.5


def make_seeds(root: Path) -> dict[str, dict]:
    """Small seed files, an image and a camera for each."""
    rng = np.random.default_rng(0)
    cam = Camera(24, 16, 20.0, 20.0, 12.0, 8.0)
    save_camera(cam, root / "camera.json")
    save_image(root / "source.png", rng.random((16, 24, 3)))
    flash3d = grid_scene(16, 24, 2, 4, cam, sh_k=3)
    inria = grid_scene(16, 24, 1, 0, cam, sh_k=15, seed=1)
    inria.extra = {a: rng.standard_normal(len(inria)).astype(np.float32) for a in ("nx", "ny")}
    inria.extra["nz"] = np.ones(len(inria), np.float32)
    sharp_cam = Camera(16, 16, 14.0, 14.0, 8.0, 8.0)
    sharp = grid_scene(16, 16, 2, 0, sharp_cam, sh_k=0, seed=2)
    sharp.header, sharp.layout = sharp_header(len(sharp), 32, 32, 28.0), "sharp"
    save_image(root / "sharp.png", rng.random((16, 16, 3)))
    seeds = {}
    for name, gs, fmt in (
        ("inria", inria, "binary_little_endian"),
        ("flash3d", flash3d, "binary_little_endian"),
        ("sharp", sharp, "binary_little_endian"),
        ("ascii", flash3d.subset(np.arange(0, len(flash3d), 8)), "ascii"),
    ):
        path = root / f"{name}.ply"
        write_gaussians(gs, path, format=fmt)
        image = root / ("sharp.png" if name == "sharp" else "source.png")
        camera = [] if name == "sharp" else ["--camera", str(root / "camera.json")]
        # The values a correct read gives, in memory: a read set maps its file.
        ref = read_gaussians(path)
        values = {k: np.array(v) for k, v in ref.param_arrays().items()}
        values.update({f"extra:{k}": np.array(v) for k, v in ref.extra.items()})
        seeds[name] = {"bytes": path.read_bytes(), "image": image, "camera": camera,
                       "values": values, "set": ref, "format": fmt}  # fmt: skip
    return seeds


# The largest float32 log-scale whose exp is finite (float32(log(max)) rounds up past it),
# written out so that an older phgs can be fuzzed by the same rule.
SCALE_LIMIT = float(np.nextafter(np.float32(np.log(np.finfo(np.float32).max)), np.float32(0)))
BIG = 12_000  # rows of a tiled mutant: where a per-pass or quadratic cost shows as a hang


def geometry_mutant(seed: dict, path: Path, rng: random.Random) -> list[str]:
    """Write a valid file of the seed's layout with degenerate values to ``path``; a
    quarter of them (but SHARP's, whose header holds its grid) tiled to ``BIG`` rows first,
    copies exactly on each other or a little apart."""
    from dataclasses import replace

    gs, tags = seed["set"], []
    if gs.layout != "sharp" and rng.randint(0, 3) == 0:
        gs = gs.subset(np.tile(np.arange(len(gs)), -(-BIG // len(gs))))
        tags.append("tiled")
        if rng.randint(0, 1):
            jitter = np.random.default_rng(rng.randint(0, 2**31)).normal(size=gs.means.shape)
            gs = replace(gs, means=(gs.means + 1e-3 * jitter).astype(np.float32))
            tags[-1] = "tiled+jitter"
    params = {k: np.array(v, dtype=np.float32) for k, v in gs.param_arrays().items()}
    with np.errstate(all="ignore"):
        done = degenerate(params, rng.randint)
    write_gaussians(replace(gs, **params), path, format=seed["format"])
    return tags + done


def output_check(mutant: Path, out: Path, drop_invalid: bool):
    """In the child after exit 0: the output is finite (every value, and every scale as a
    float32, checked here rather than by the phgs under test) and holds floor(r * N)."""

    def check() -> int:
        n = read_gaussians(mutant)
        n = int((~n.invalid_mask()).sum()) if drop_invalid else len(n)
        got = read_gaussians(out)
        finite = all(np.isfinite(v).all() for v in got.param_arrays().values())
        if not finite or (got.log_scales > SCALE_LIMIT).any():
            return NONFINITE
        return 0 if len(got) == keep_count(n, keep=KEEP) else WRONG_COUNT

    return check


def same_values(path: Path, values: dict) -> bool:
    gs = read_gaussians(path)
    got = {k: v for k, v in gs.param_arrays().items()}
    got.update({f"extra:{k}": v for k, v in gs.extra.items()})
    if got.keys() != values.keys():
        return False
    return all(
        a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        for a, b in ((got[k], values[k]) for k in values)
    )


def run_child(argv, err_path: Path, limit: int, timeout: float, check=None):
    """Run ``phgs argv`` in a forked child. Returns (exit code or None if hung, signal,
    stderr text, peak RSS in MB)."""
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = TRACEBACK
        try:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(fd, 2)
            os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
            code = phgs_main(argv)
            if code == 0 and check is not None:
                verdict = check()
                # same_values says True / False; an output check gives an exit code.
                code = CORRUPT if verdict is False else 0 if verdict is True else verdict
        except MemoryError:
            code = OOM
        except BaseException:
            traceback.print_exc()
            code = TRACEBACK
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    deadline = time.monotonic() + timeout
    while True:
        wpid, status, usage = os.wait4(pid, os.WNOHANG)
        if wpid:
            break
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            _, status, usage = os.wait4(pid, 0)
            return None, None, err_path.read_text(errors="replace"), usage.ru_maxrss / 1024
        time.sleep(0.001)
    text = err_path.read_text(errors="replace") if err_path.exists() else ""
    if os.WIFSIGNALED(status):
        return None, os.WTERMSIG(status), text, usage.ru_maxrss / 1024
    return os.WEXITSTATUS(status), None, text, usage.ru_maxrss / 1024


def classify(code, sig, err: str) -> str:
    if code is None:
        return "hang" if sig is None else "crash"
    if code == 0:
        return "valid"
    if code == CORRUPT:
        return "accepted-corrupt"
    if code == OOM:
        return "memory"
    if code == NONFINITE:
        return "non-finite"
    if code == WRONG_COUNT:
        return "wrong-count"
    lines = err.splitlines()
    if code in (1, 2) and len(lines) == 1 and lines[0].startswith("phgs: "):
        return "refused"
    return "traceback"


def vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    return 0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mutants", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per run")
    ap.add_argument("--memory-mb", type=int, default=1500, help="address space per run, MB "
                    "above this process's")  # fmt: skip
    ap.add_argument("--save", type=Path, help="folder for the mutants that did not pass")
    ap.add_argument("--kind", choices=["header", "geometry"], default="header")
    ap.add_argument("--checkpoint", type=Path, help="JSON state: saved every 25 mutants, "
                    "resumed from when it exists")  # fmt: skip
    ap.add_argument("--hours", type=float, help="stop after this much wall time")
    args = ap.parse_args()
    app.registered_commands  # noqa: B018 - the Typer app is built before the forks
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        seeds = make_seeds(root)
        limit = vm_size() + args.memory_mb * 2**20
        names = list(seeds)
        counts = {n: Counter() for n in names}
        examples: list[str] = []
        peak, wall_before, first = 0.0, 0.0, 0
        state = _load_checkpoint(args)
        if state is not None:
            counts = {n: Counter(state["counts"][n]) for n in names}
            examples, peak, wall_before = state["examples"], state["peak"], state["wall"]
            first = state["next"]
            rng.setstate(_tuples(state["rng"]))
            print(f"  resumed at mutant {first} ({wall_before:.0f} s before)", file=sys.stderr)
        _warm(seeds[names[1]], root)
        parent_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t0 = time.perf_counter()
        mutant, err, out = root / "mutant.ply", root / "stderr.txt", root / "out.ply"
        done = first
        for i in [*range(-len(names), 0), *range(first, args.mutants)]:
            spent = wall_before + time.perf_counter() - t0
            if args.hours is not None and spent > args.hours * 3600:
                break
            name = names[i % len(names)]
            seed = seeds[name]
            edits: list[str] = []
            if i < 0:  # the seeds themselves first: every run on them must succeed
                mutant.write_bytes(seed["bytes"])
                must = False
            elif args.kind == "geometry":
                edits, must = geometry_mutant(seed, mutant, rng), False
            else:
                data, must = mutate(seed["bytes"], rng.randint)
                mutant.write_bytes(data)
            data = mutant.read_bytes()
            counts[name]["must-refuse"] += must and i >= 0
            digest = hashlib.sha256(data).digest()
            check = (lambda v=seed["values"]: same_values(mutant, v)) if must else None
            compact = ["compact", str(mutant), "--image", str(seed["image"]), *seed["camera"],
                       "-T", "0", "--keep", str(KEEP), "-o", str(out), "--force",
                       "--quiet"]  # fmt: skip
            if args.kind == "header":
                runs = [(["stats", "--json", str(mutant)], check),
                        ([*compact, "--fit-steps", "0"], None)]  # fmt: skip
            else:  # a short fit too: its overflow guards are part of what is tried
                runs = [(["stats", "--json", str(mutant)], None),
                        ([*compact, "--fit-steps", "3", "--fit-views", "1"],
                         output_check(mutant, out, False)),
                        ([*compact, "--fit-steps", "0", "--drop-invalid"],
                         output_check(mutant, out, True))]  # fmt: skip
            for argv, chk in runs:
                out.unlink(missing_ok=True)
                code, sig, text, rss = run_child(argv, err, limit, args.timeout, chk)
                peak = max(peak, rss)
                outcome = classify(code, sig, text)
                if hashlib.sha256(mutant.read_bytes()).digest() != digest:
                    outcome = "input-changed"
                if i < 0:
                    if outcome != "valid":
                        sys.exit(f"seed {name} fails {argv[0]}: {outcome}: {text}")
                    continue
                counts[name][outcome] += 1
                counts[name]["tried"] += 1
                if outcome not in ("valid", "refused"):
                    what = f" ({', '.join(edits)})" if edits else ""
                    if len(examples) < 8:
                        flags = [a for a in argv[2:] if a in ("--json", "--drop-invalid")]
                        examples.append(f"{name} #{i}{what} {' '.join(argv[:1] + flags)}: "
                                        f"{outcome}: {text[-400:]!r}")  # fmt: skip
                    if args.save:
                        args.save.mkdir(parents=True, exist_ok=True)
                        (args.save / f"{name}_{i}_{argv[0]}_{outcome}.ply").write_bytes(data)
            out.unlink(missing_ok=True)
            if i >= 0:
                done = i + 1
                if args.checkpoint and done % 25 == 0:
                    _save_checkpoint(args, counts, examples, peak,
                                     wall_before + time.perf_counter() - t0, done, rng)  # fmt: skip
                if done % 500 == 0:
                    print(f"  {done} mutants, {wall_before + time.perf_counter() - t0:.0f} s",
                          file=sys.stderr)  # fmt: skip
        wall = wall_before + time.perf_counter() - t0
        if args.checkpoint:
            _save_checkpoint(args, counts, examples, peak, wall, done, rng)
    cols = ["tried", *OUTCOMES]
    n_runs = 2 if args.kind == "header" else 3
    what = "stats, compact" if args.kind == "header" else "stats, compact, compact --drop-invalid"
    print(f"{done} of {args.mutants} {args.kind} mutants (seed {args.seed}), {n_runs} runs each "
          f"({what}), {wall:.0f} s, {args.timeout:g} s limit per run")  # fmt: skip
    print(f"{'seed file':10}" + "".join(f"{c:>17}" for c in cols))
    total = Counter()
    for n in names:
        total.update(counts[n])
        print(f"{n:10}" + "".join(f"{counts[n][c]:17d}" for c in cols))
    print(f"{'all':10}" + "".join(f"{total[c]:17d}" for c in cols))
    if args.kind == "header":
        print(f"mutants with exactly one change a reader can always detect (checked for "
              f"accepted-corrupt): {total['must-refuse']}")  # fmt: skip
    passed = total["valid"] + total["refused"]
    print(f"passed {passed} of {total['tried']} runs; peak RSS of a child {peak:.0f} MB "
          f"(this process at fork: {parent_rss:.0f} MB, limit +{args.memory_mb} MB)")  # fmt: skip
    for e in examples:
        print("  " + e)
    sys.exit(0 if passed == total["tried"] else 1)


def _warm(seed: dict, root: Path) -> None:
    """One compact with a fit in this process, so that every child inherits the compiled
    kernels loaded instead of loading them from the cache (most of a short run)."""
    import contextlib
    import io

    path, out = root / "warm.ply", root / "warm_out.ply"
    path.write_bytes(seed["bytes"])
    argv = ["compact", str(path), "--image", str(seed["image"]), *seed["camera"], "-T", "0",
            "--fit-steps", "1", "--fit-views", "1", "--keep", str(KEEP), "-o", str(out),
            "--quiet"]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        if phgs_main(argv) != 0:
            sys.exit("the warm-up compact failed")
    out.unlink()


def _load_checkpoint(args) -> dict | None:
    if args.checkpoint is None or not args.checkpoint.exists():
        return None
    state = json.loads(args.checkpoint.read_text())
    mine = {"kind": args.kind, "seed": args.seed, "timeout": args.timeout}
    if {k: state.get(k) for k in mine} != mine:
        sys.exit(f"{args.checkpoint} is of another run ({state.get('kind')}, seed "
                 f"{state.get('seed')}, timeout {state.get('timeout')})")  # fmt: skip
    return state


def _save_checkpoint(args, counts, examples, peak, wall, done, rng) -> None:
    state = {"kind": args.kind, "seed": args.seed, "timeout": args.timeout, "next": done,
             "wall": wall, "peak": peak, "examples": examples, "rng": rng.getstate(),
             "counts": {n: dict(c) for n, c in counts.items()}}  # fmt: skip
    tmp = args.checkpoint.with_suffix(".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, args.checkpoint)


def _tuples(x):
    """JSON's lists back into the tuples random.Random.setstate wants."""
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


if __name__ == "__main__":
    main()
