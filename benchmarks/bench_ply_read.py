"""PLY reading: plyfile's memory map against a buffer read, and ``phgs stats`` peak memory.

Part 1, in process (median of ``--runs``): reading a SHARP-size file (1,179,648 rows) and a
Flash3D-size file (286,720 rows, SH degree 1) with

- ``buffer``: the whole file read into a numpy buffer, records viewed with ``np.frombuffer``;
- ``plyfile``: ``PlyData.read(path, mmap="c")``;
- ``phgs``: ``read_ply`` (its own header parser, then plyfile's map);

once just reading and once reading plus a sum of every record (what ``stats`` touches), and
``file_stats`` end to end. Also ASCII (plyfile's row-by-row reader against phgs's) and a
``face`` element of a million empty lists (plyfile's row-by-row list reader against phgs's).

Part 2, one process each: peak resident memory of ``phgs stats --json`` on these files and on
big-endian, ASCII, mixed float/double and face-list variants, against the limit of twice the
file plus 200 MB.

Usage (from the repository root; PYTHONPATH makes a checkout's code the one measured):
    PYTHONPATH=. python benchmarks/bench_ply_read.py [--runs 7]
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

import numpy as np
from plyfile import PlyData

from phgs_cli.io.ply import read_gaussians, read_ply, write_gaussians
from phgs_cli.stats import file_stats


def median_s(fn, runs: int) -> float:
    fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def vertex_layout(path: Path) -> tuple[np.dtype, int, int]:
    """Record dtype, count and byte offset of the vertex element (the first element)."""
    header = read_ply(path)
    vertex = header.element("vertex")
    size = path.stat().st_size
    return (
        vertex.data.dtype,
        vertex.count,
        size - sum(e.count * e.data.dtype.itemsize for e in header.elements),
    )


def buffer_read(path: Path, layout) -> np.ndarray:
    """The reader phgs had: the file into a numpy buffer, the vertex records viewed in it."""
    with open(path, "rb") as fh:
        buf = np.empty(os.fstat(fh.fileno()).st_size, dtype=np.uint8)
        fh.readinto(memoryview(buf))
    dtype, count, offset = layout
    return np.frombuffer(buf, dtype, count, offset)


def touch(records: np.ndarray) -> float:
    return float(records.view(np.uint8).sum(dtype=np.uint64))


def face_file(path: Path, src: Path, faces: int) -> None:
    """``src``'s vertex element plus a face element of ``faces`` empty lists."""
    raw = src.read_bytes()
    end = raw.index(b"end_header\n")
    head = raw[:end] + f"element face {faces}\nproperty list uchar int vertex_indices\n".encode()
    path.write_bytes(head + raw[end:] + bytes(faces))


def wall_and_peak(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of ``cmd``, measured by /usr/bin/time: a child forked
    from this large process would count this process's pages in its own peak."""
    res = subprocess.run(
        ["/usr/bin/time", "-f", "%e %M", *cmd], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.decode()}")
    wall, kib = res.stderr.decode().split()[-2:]
    return float(wall), int(kib) * 1024 / 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        subprocess.run(
            [sys.executable, str(Path(__file__).with_name("bench_io.py")), "--make", tmp],
            check=True,
        )
        files = {"sharp": root / "sharp.ply", "flash3d": root / "flash3d.ply"}
        print(f"{'file':9} {'reader':9} {'read s':>8} {'read+touch s':>13}")
        for name, p in files.items():
            layout = vertex_layout(p)
            for label, fn in (
                ("buffer", lambda p=p, layout=layout: buffer_read(p, layout)),
                ("plyfile", lambda p=p: PlyData.read(str(p), mmap="c")["vertex"].data),
                ("phgs", lambda p=p: read_ply(p).element("vertex").data),
            ):
                t1 = median_s(fn, args.runs)
                t2 = median_s(lambda fn=fn: touch(fn()), args.runs)
                print(f"{name:9} {label:9} {t1:8.4f} {t2:13.4f}")
            t = median_s(lambda p=p: file_stats(p), args.runs)
            print(f"{name:9} {'stats':9} {t:8.4f}   (file_stats in process)")

        # ASCII and list elements, where plyfile reads row by row.
        small = root / "small.ply"
        gs = read_gaussians(files["flash3d"]).subset(np.arange(20000))
        write_gaussians(gs, small)
        ascii_path = root / "ascii.ply"
        write_gaussians(gs, ascii_path, format="ascii")
        face = root / "face.ply"
        face_file(face, files["sharp"].with_name("flash3d.ply"), 1_000_000)
        for label, p in (("ascii 20k", ascii_path), ("face 1M", face)):
            t_pf = median_s(lambda p=p: PlyData.read(str(p), mmap="c"), 1)
            t_ph = median_s(lambda p=p: read_ply(p), 3)
            print(f"{label:9} plyfile {t_pf:8.3f} s   phgs {t_ph:8.3f} s")

        # Peak memory of whole `phgs stats` processes.
        variants = dict(files)
        big = root / "sharp_be.ply"
        write_gaussians(read_gaussians(files["sharp"]), big, format="binary_big_endian")
        variants["sharp big-endian"] = big
        variants["flash3d ascii"] = root / "flash3d_ascii.ply"
        write_gaussians(read_gaussians(files["flash3d"]), variants["flash3d ascii"], format="ascii")
        variants["face 1M"] = face
        mixed = root / "mixed.ply"
        raw = (
            files["flash3d"]
            .read_bytes()
            .replace(b"property float opacity", b"property double opacity", 1)
        )
        hdr_end = raw.index(b"end_header\n") + len(b"end_header\n")
        src = read_gaussians(files["flash3d"])
        src_header = read_ply(files["flash3d"])
        rec = src_header.element("vertex").data
        src_names = [p.name for p in read_ply(files["sharp"]).element("vertex").properties]
        dt = np.dtype([(f, "<f8" if f == "opacity" else "<f4") for f in rec.dtype.names])
        mixed.write_bytes(raw[:hdr_end] + rec.astype(dt).tobytes())
        del src, src_header, rec
        variants["flash3d mixed f4/f8"] = mixed
        # The shortest ASCII rows there are: each value 2 bytes of text, 4 in memory.
        zeros = root / "zeros_ascii.ply"
        n = 1_179_648
        zeros.write_bytes(
            b"ply\nformat ascii 1.0\n"
            + f"element vertex {n}\n".encode()
            + b"".join(f"property float {p}\n".encode() for p in src_names)
            + b"end_header\n"
            + b"0 0 0 0 0 0 0 0 0 0 0 0 0 0\n" * n
        )
        variants["SHARP-size ascii zeros"] = zeros
        phgs = [sys.executable, "-m", "phgs_cli", "stats", "--json"]
        print(f"\n{'stats on':22} {'file MB':>8} {'median s':>9} {'peak MB':>8} {'limit MB':>9}")
        for name, p in variants.items():
            size = p.stat().st_size / 1e6
            runs = [wall_and_peak(phgs + [str(p)]) for _ in range(3)]
            wall = statistics.median(r[0] for r in runs)
            peak = max(r[1] for r in runs)
            limit = 2 * size + 200
            flag = "" if peak <= limit else "  OVER"
            print(f"{name:22} {size:8.1f} {wall:9.2f} {peak:8.0f} {limit:9.0f}{flag}")


if __name__ == "__main__":
    main()
