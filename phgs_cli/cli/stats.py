"""``phgs stats``: storage and contents of Gaussian files, side by side."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from phgs_cli.cli.console import err, human_bytes, print_json
from phgs_cli.cli.options import JsonOpt, QuietOpt
from phgs_cli.errors import PhgsError

BARS = " ▁▂▃▄▅▆▇█"


def stats(
    files: Annotated[
        list[Path],
        typer.Argument(help="Gaussian files (.ply, .compressed.ply, .spz, .sog, .splat)."),
    ],
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
) -> int:
    """Show format, layout, count, storage, parameter ranges, opacity histogram and camera.

    Reads .ply, .compressed.ply, .spz, .sog and .splat. --json prints {"files": [...]}.

    Example: phgs stats dense.ply dense.compact.ply
    """
    from phgs_cli.stats import file_stats

    docs, failed = [], 0
    for f in files:
        try:
            docs.append(file_stats(f))
        except PhgsError as exc:
            if len(files) == 1 and not json_out:
                raise
            failed += 1
            docs.append({"file": str(f), "error": str(exc)})
            if not quiet:
                sys.stderr.write(f"phgs: {exc}\n")  # one line, never wrapped
    if json_out:
        # One shape for one file or many, a bad file an "error" entry either way.
        print_json({"files": docs})
    elif not quiet:
        good = [d for d in docs if "error" not in d]
        _render(good, parameters=len(good) > 1)
        if len(good) == 1:
            _render_parameters(good[0])
    if not quiet:
        for d in docs:
            for w in d.get("warnings", []):
                err.print(f"phgs: warning: {w}", markup=False, soft_wrap=True)
    return 1 if failed else 0


def _fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.4g}"


def _hist(counts: list[int]) -> str:
    peak = max(counts) or 1
    return "".join(BARS[round(c / peak * (len(BARS) - 1))] for c in counts)


def _render(docs: list[dict], parameters: bool) -> None:
    from rich.table import Table

    if not docs:
        return
    t = Table(title="phgs stats", title_justify="left")
    t.add_column("")
    for d in docs:
        t.add_column(Path(d["file"]).name, justify="right", overflow="fold")

    def row(label, fn):
        t.add_row(label, *[fn(d) for d in docs])

    row("layout", lambda d: d["layout"])
    row("format", lambda d: d["format"])
    row("Gaussians", lambda d: f"{d['gaussians']:,}")
    row("properties", lambda d: f"{len(d['properties'])} ({', '.join(d['property_types'])})")
    row("floats per Gaussian (C)", lambda d: str(d["floats_per_gaussian"]))
    row("float32 storage n*C*4", lambda d: human_bytes(d["float32_bytes"]))
    row("file size", lambda d: human_bytes(d["file_bytes"]))
    row("bytes per Gaussian", lambda d: f"{d['bytes_per_gaussian']:.2f}")
    for name in docs[0]["parameters"] if parameters else []:
        row(
            f"{name} min/median/max",
            lambda d, n=name: (
                "/".join(_fmt(d["parameters"][n][k]) for k in ("min", "median", "max"))
                if n in d["parameters"]
                else "-"
            ),
        )
    row("NaN / Inf values", lambda d: _nan_inf(d))
    row("opacity histogram 0..1", lambda d: _hist(d["opacity_histogram"]["counts"]))
    row("opacity < 1/255", lambda d: f"{d['low_opacity_share']:.2%}")
    row(
        "bounding box",
        lambda d: (
            "-"
            if d["bbox"]["min"] is None
            else " ".join(
                f"{a:.3g}..{b:.3g}" for a, b in zip(d["bbox"]["min"], d["bbox"]["max"], strict=True)
            )
        ),
    )
    row("embedded camera", _camera)
    row(
        "grid",
        lambda d: "-" if d["grid"] is None else "{K} x {H} x {W} ({name})".format(**d["grid"]),
    )
    row(
        "other elements",
        lambda d: ", ".join(f"{e['name']}[{e['count']}]" for e in d["elements"]) or "-",
    )
    err.print(t)


def _render_parameters(d: dict) -> None:
    from rich.table import Table

    t = Table(title=f"parameters of {Path(d['file']).name}", title_justify="left")
    for col in ("", "min", "max", "median", "mean", "std", "NaN", "Inf", "histogram"):
        if col == "histogram":
            t.add_column(col, no_wrap=True, min_width=16)
        else:
            t.add_column(col, justify="left" if not col else "right", no_wrap=True)
    for name, s in d["parameters"].items():
        t.add_row(
            name, *(_fmt(s[k]) for k in ("min", "max", "median", "mean", "std")),
            str(s["nan"]), str(s["inf"]), _hist(s["histogram"]) if s["histogram"] else "-",
        )  # fmt: skip
    err.print(t)
    err.print("opacity is after the sigmoid, scales after exp; f_rest pools every coefficient")
    if d.get("file_format") != "ply":
        err.print(f"{d['format']} stores: " + "; ".join(
            f"{k} {v}" for k, v in d["quantisation"].items()
        ))  # fmt: skip


def _nan_inf(d: dict) -> str:
    nan = sum(p["nan"] for p in d["parameters"].values())
    inf = sum(p["inf"] for p in d["parameters"].values())
    return f"{nan} / {inf}"


def _camera(d: dict) -> str:
    c = d["camera"]
    if c is None:
        return d.get("camera_error") or "-"
    return f"{c['width']}x{c['height']} f={c['fx']:.1f},{c['fy']:.1f} c={c['cx']:.1f},{c['cy']:.1f}"
