"""Time and peak memory of ``phgs`` refusing inputs that would make it allocate gigabytes.

Each case is a real file, refused by a limit that is checked before anything is allocated:

- ``image``: a valid 24000 x 16000 PNG of 1.1 MB (384 MP; decoded it would be 1.15 GB of
  bytes and 4.6 GB as float RGB) as the source image of ``phgs compact``;
- ``weights``: a valid safetensors refiner whose config declares 2,000,000 hidden units
  (its tensors are a 16-unit model's) for ``phgs compact -T 1 --weights``;
- ``camera``: a 100000 x 100000 camera for ``phgs render``;
- ``baseline``: ``phgs compact -T 0`` of the bundled example, for scale.

Prints per case the median wall time of several runs, the peak resident memory (MB = 10^6
bytes) and the one line phgs printed. Usage: python benchmarks/bench_limits.py [--runs 5]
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
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "room"


def big_png(path: Path, w: int = 24000, h: int = 16000) -> None:
    """A valid all-black RGB PNG of w x h, compressed row by row (never held in memory)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")
        )

    z = zlib.compressobj(9)
    row = b"\0" * (1 + 3 * w)  # filter byte 0, then the pixels
    idat = b"".join(z.compress(row) for _ in range(h)) + z.flush()
    ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat)
                     + chunk(b"IEND", b""))  # fmt: skip


def wide_weights(path: Path) -> None:
    from safetensors.torch import load_file, save_file

    from phgs_cli.refine import RefinerConfig, RefinerModel, save_refiner
    from phgs_cli.refine.weights import read_metadata

    save_refiner(RefinerModel(RefinerConfig(hidden=16)), path)
    meta = read_metadata(path)
    meta["config"] = json.dumps({"feat_dim": 64, "hidden": 2_000_000})
    save_file(load_file(str(path)), str(path), metadata=meta)


def timed(cmd: list[str]) -> tuple[float, float, str, int]:
    """Wall seconds, peak RSS (MB), last stderr line and exit code of one process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.read().decode()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    line = err.strip().splitlines()[-1] if err.strip() else ""
    return wall, usage.ru_maxrss * 1024 / 1e6, line, os.waitstatus_to_exitcode(status)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    phgs = [sys.executable, "-m", "phgs_cli"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        big_png(d / "big.png")
        wide_weights(d / "wide.safetensors")
        (d / "big.json").write_text(json.dumps(
            {"width": 100000, "height": 100000, "fx": 5e4, "fy": 5e4, "cx": 5e4, "cy": 5e4}
        ))  # fmt: skip
        base = [*phgs, "compact", str(EXAMPLE / "dense.ply"), "--camera",
                str(EXAMPLE / "camera.json"), "--keep", "0.5", "-o", str(d / "o.ply"),
                "--force"]  # fmt: skip
        cases = {
            "baseline": [*base, "--image", str(EXAMPLE / "source.png"), "-T", "0", "-q"],
            "image": [*base, "--image", str(d / "big.png"), "-T", "0"],
            "weights": [*base, "--image", str(EXAMPLE / "source.png"), "-T", "1",
                        "--weights", str(d / "wide.safetensors")],
            "camera": [*phgs, "render", str(EXAMPLE / "dense.ply"), "-c", str(d / "big.json"),
                       "-o", str(d / "r.png"), "--force"],
        }  # fmt: skip
        sizes = {"image": d / "big.png", "weights": d / "wide.safetensors"}
        for name, cmd in cases.items():
            timed(cmd)  # warm the page cache
            res = [timed(cmd) for _ in range(args.runs)]
            wall = statistics.median(r[0] for r in res)
            rss = max(r[1] for r in res)
            size = f", file {sizes[name].stat().st_size / 1e6:.2f} MB" if name in sizes else ""
            print(f"{name}: exit {res[0][3]}, median {wall:.2f} s, peak {rss:.0f} MB{size}")
            if res[0][2] and name != "baseline":
                print(f"  {res[0][2]}")


if __name__ == "__main__":
    main()
