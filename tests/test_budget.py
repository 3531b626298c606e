"""phgs_cli.io.formats.budget and ``--max-mb``: the budget is the written file's bytes."""

from __future__ import annotations

import json

import pytest
from plyfile import PlyData

from phgs_cli.cli import main

FORMATS = ["ply", "ascii.ply", "compressed.ply", "spz", "spz3", "sog", "splat"]
BUDGET = 300_000  # --max-mb 0.3


def _compact(example_dir, out, *extra):
    return [
        "compact", str(example_dir / "dense.ply"), "-i", str(example_dir / "source.png"),
        "-c", str(example_dir / "camera.json"), "-T", "0", "--fit-steps", "0",
        "-o", str(out), "--json", *extra,
    ]  # fmt: skip


def _target(tmp_path, name):
    """The output path and the extra flags of one case of FORMATS."""
    if name == "ascii.ply":
        return tmp_path / "o.ply", ["--ply-format", "ascii"]
    if name == "spz3":
        return tmp_path / "o.spz", ["--spz-version", "3"]
    return tmp_path / f"o.{name}", []


def _header_bytes(path) -> int:
    data = path.read_bytes()
    return data.index(b"end_header\n") + len(b"end_header\n")


@pytest.mark.parametrize("name", FORMATS)
def test_max_mb_is_the_written_file_in_its_format(example_dir, tmp_path, capsys, name):
    out, extra = _target(tmp_path, name)
    assert main(_compact(example_dir, out, "--max-mb", "0.3", *extra)) == 0
    rep = json.loads(capsys.readouterr().out)
    size = out.stat().st_size
    n = rep["gaussians_after"]
    assert size <= BUDGET and rep["file_bytes_after"] == size
    assert rep["max_file_bytes"] == BUDGET
    assert rep["float32_bytes_after"] == n * rep["floats_per_gaussian_after"] * 4
    if name == "ply":
        # Fixed-size records: the most that fit, one more would not.
        vertex = PlyData.read(str(out))["vertex"]
        row = sum(vertex.data.dtype[i].itemsize for i in range(len(vertex.data.dtype)))
        assert len(vertex.data) == n and size == _header_bytes(out) + n * row
        assert size + row > BUDGET
    elif name == "splat":
        assert n == BUDGET // 32 and size == 32 * n
    elif name == "compressed.ply":
        sh = PlyData.read(str(out))["sh"] if rep["sh_degree"] else None
        per = 16 + (len(sh.properties) if sh is not None else 0)
        # The next Gaussian costs its record, maybe a chunk-table row (18 floats) and a digit.
        assert size + per + 18 * 4 + 2 > BUDGET and BUDGET - size < per + 18 * 4 + 2
    else:
        # Sizes that depend on the values: under the budget, and not far under it.
        assert size > 0.8 * BUDGET


@pytest.mark.parametrize("name", FORMATS)
def test_a_budget_below_one_gaussian_is_one_refusal(example_dir, tmp_path, capsys, name):
    out, extra = _target(tmp_path, name)
    assert main(_compact(example_dir, out, "--max-mb", "0.00001", *extra)) == 2
    got = capsys.readouterr()
    assert got.out == "" and got.err.count("\n") == 1
    assert got.err.startswith("phgs: --max-mb 1e-05 is below the smallest ")
    assert "bytes, one Gaussian)" in got.err
    assert not out.exists()


def test_sh_degree_and_dropped_normals_count_in_the_budget(example_dir, tmp_path, capsys):
    full, fewer = tmp_path / "a.ply", tmp_path / "b.ply"
    assert main(_compact(example_dir, full, "--max-mb", "0.3")) == 0
    n_full = json.loads(capsys.readouterr().out)["gaussians_after"]
    assert main(_compact(example_dir, fewer, "--max-mb", "0.3", "--sh-degree", "0")) == 0
    rep = json.loads(capsys.readouterr().out)
    # Fewer floats a Gaussian: more Gaussians in the same file size, still within it.
    assert rep["gaussians_after"] > n_full and fewer.stat().st_size <= BUDGET
    vertex = PlyData.read(str(fewer))["vertex"]
    row = 4 * len(vertex.properties)
    assert fewer.stat().st_size + row > BUDGET


def test_a_file_over_the_budget_is_reduced_again(example_dir, tmp_path, capsys, monkeypatch):
    """Where the measured count is too high (the reduced set encodes larger than the random
    subsets did), the written file is still within the budget."""
    import phgs_cli.io.formats.budget as budget

    monkeypatch.setattr(budget, "_measured_count", lambda gs, *a, **k: len(gs))
    out = tmp_path / "o.spz"
    assert main(_compact(example_dir, out, "--max-mb", "0.3")) == 0
    rep = json.loads(capsys.readouterr().out)
    assert out.stat().st_size <= BUDGET and rep["gaussians_after"] < rep["gaussians_before"]


def test_skip_existing_knows_the_count_of_a_budget(example_dir, tmp_path):
    from phgs_cli.batch.resume import output_complete
    from phgs_cli.fit import FitOptions
    from phgs_cli.options import CompactOptions, ReduceOptions, RefinerOptions
    from phgs_cli.pipeline import compact_file

    def opts(max_mb):
        return CompactOptions(
            reduce=ReduceOptions(max_mb=max_mb),
            refiner=RefinerOptions(steps=0),
            fit=FitOptions(iterations=0),
        )

    out = tmp_path / "o.ply"
    row = {"ply": str(example_dir / "dense.ply"), "output": str(out)}
    compact_file(row["ply"], example_dir / "source.png", opts(0.3), output=out,
                 camera_path=example_dir / "camera.json")  # fmt: skip
    assert output_complete(row, opts(0.3))
    assert not output_complete(row, opts(0.4))
    assert not output_complete(row, opts(0.2))


@pytest.mark.parametrize("ext", [".ply", ".spz"])
def test_a_sharp_file_budget_counts_its_camera_elements(example_dir, tmp_path, capsys, ext):
    from dataclasses import replace

    import numpy as np

    from phgs_cli.io.image import save_image
    from phgs_cli.io.ply import read_gaussians, write_gaussians
    from phgs_cli.io.ply.sharp import sharp_header

    n = 2 * 24 * 32
    part = read_gaussians(example_dir / "dense.ply").subset(np.arange(n)).with_sh_degree(0)
    sharp = replace(part, header=sharp_header(n, 64, 48, 60.0), layout="sharp")
    ply = tmp_path / "sharp.ply"
    write_gaussians(sharp, ply)
    save_image(tmp_path / "src.png", np.random.default_rng(0).random((24, 32, 3)))
    out, budget = tmp_path / f"o{ext}", 20_000
    args = ["compact", str(ply), "-i", str(tmp_path / "src.png"), "--max-mb", "0.02", "-T", "0",
            "--fit-steps", "0", "-o", str(out), "--json"]  # fmt: skip
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    size = out.stat().st_size
    assert size <= budget and rep["gaussians_after"] < n
    if ext == ".ply":
        # Everything but the vertex records: header and SHARP's camera elements.
        data = PlyData.read(str(out))
        vertex = data["vertex"]
        row = 4 * len(vertex.properties)
        assert [e.name for e in data.elements][1:3] == ["extrinsic", "intrinsic"]
        assert size + row > budget
