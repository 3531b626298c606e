"""End-to-end CLI behaviour: compact, stats, manifests, JSON, and what gets imported."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import random_gaussians
from plyfile import PlyData

from phgs_cli.cli import main
from phgs_cli.io.camera import Camera
from phgs_cli.io.image import save_image
from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.io.ply.sharp import sharp_header


def run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_compact_example_keeps_exact_count_and_layout(example_dir, tmp_path, capsys):
    out = tmp_path / "c.ply"
    report = tmp_path / "r.json"
    code, stdout, _ = run(
        capsys,
        "compact",
        example_dir / "dense.ply",
        "--image",
        example_dir / "source.png",
        "--camera",
        example_dir / "camera.json",
        "--keep",
        "0.25",
        "-T",
        "0",
        "--method",
        "prune",
        "-o",
        out,
        "--report",
        report,
        "--json",
    )
    assert code == 0
    rep = json.loads(stdout)
    assert rep == json.loads(report.read_text())
    dense = read_gaussians(example_dir / "dense.ply")
    n = len(dense)
    assert rep["gaussians_before"] == n and rep["gaussians_after"] == n // 4
    assert rep["float32_bytes_before"] == n * 23 * 4
    assert rep["float32_bytes_after"] == (n // 4) * 23 * 4
    assert rep["file_bytes_after"] == out.stat().st_size
    src = PlyData.read(str(example_dir / "dense.ply"))["vertex"]
    got = PlyData.read(str(out))["vertex"]
    assert [p.name for p in got.properties] == [p.name for p in src.properties]
    # Every kept row is an input row, unchanged, in input order.
    kept = read_gaussians(out)
    rows = {tuple(r) for r in dense.means.tolist()}
    assert all(tuple(r) in rows for r in kept.means.tolist())
    idx = [int(np.flatnonzero((dense.means == m).all(1))[0]) for m in kept.means[:50]]
    assert idx == sorted(idx)


def test_compact_seed_is_deterministic_and_default_output(example_dir, tmp_path, capsys):
    import shutil

    for name in ("dense.ply", "source.png", "camera.json"):
        shutil.copy(example_dir / name, tmp_path / name)
    args = [
        "compact",
        tmp_path / "dense.ply",
        "--image",
        tmp_path / "source.png",
        "--camera",
        tmp_path / "camera.json",
        "--keep",
        "0.5",
        "--quiet",
    ]
    assert run(capsys, *args)[0] == 0
    first = (tmp_path / "dense.compact.ply").read_bytes()
    code, out, err = run(capsys, *args)
    assert code == 1 and "output exists" in err
    assert run(capsys, *args, "--force")[:3] == (0, "", "")
    assert (tmp_path / "dense.compact.ply").read_bytes() == first
    # The merge is deterministic whatever the seed; pruning samples by it.
    prune = [*args, "--force", "--method", "prune", "-T", "0"]
    assert run(capsys, *prune)[0] == 0
    pruned = (tmp_path / "dense.compact.ply").read_bytes()
    assert pruned != first
    assert run(capsys, *prune, "--seed", "1")[0] == 0
    assert (tmp_path / "dense.compact.ply").read_bytes() != pruned


def test_compact_merge_keeps_or_merges_every_row(example_dir, tmp_path, capsys):
    out = tmp_path / "m.ply"
    code, stdout, _ = run(
        capsys, "compact", example_dir / "dense.ply", "--image", example_dir / "source.png",
        "--camera", example_dir / "camera.json", "--keep", "0.3", "-o", out, "--json",
    )  # fmt: skip
    assert code == 0
    rep = json.loads(stdout)
    dense = read_gaussians(example_dir / "dense.ply")
    merged = read_gaussians(out)
    n = len(dense)
    assert len(merged) == int(0.3 * n) == rep["gaussians_after"]
    assert rep["method"] == "merge" and rep["refine_steps"] == 0
    # r > 0.25 of a dilated file: 10 steps at 1.5x the rates
    assert rep["fit_steps"] == 10 and 0 <= rep["fit_step_kept"] <= 10
    assert rep["fit_rates"] == pytest.approx({"sh_dc": 0.015, "opacity_logits": 0.075,
                                              "log_scales": 0.0075})  # fmt: skip
    assert rep["fit_views"] == 3  # the source view and two beside it (a dilated file)
    cam = json.loads((example_dir / "camera.json").read_text())
    # A dilated file's views beside the source are the source view's size.
    assert rep["fit_view_size"] == [cam["width"], cam["height"]]
    # Every file is widened by default; a dilated one kept to at most half by 1 px.
    assert rep["antialias_px"] == 1.0
    sv = rep["source_view"]
    assert sv["psnr_output_vs_source"] >= sv["psnr_pruned_vs_source"]
    # The dense set's source-view render (made beside the fit's targets) against a render
    # made here: the photo is under the fit's working size, so both are at its size.
    from phgs_cli.evaluate.metrics import psnr
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.raster import render_image

    photo = load_image(example_dir / "source.png")
    assert max(photo.shape[:2]) <= 512 and sv["view_size"] == [photo.shape[1], photo.shape[0]]
    want = psnr(render_image(dense, load_camera(example_dir / "camera.json")), photo, crop=0.0)
    assert sv["psnr_dense_vs_source"] == want
    # Rows not merged are input rows, bit for bit; each merged one absorbed at least one
    # other input, so there are between 1 and n - m of them.
    rows = {r.tobytes() for r in dense.means}
    untouched = sum(r.tobytes() in rows for r in merged.means)
    assert rep["merged_outputs"] == len(merged) - untouched
    assert 1 <= rep["merged_outputs"] <= n - len(merged)
    assert np.isfinite(merged.means).all() and (merged.opacities <= 1.0).all()


def test_a_widening_that_costs_the_source_view_is_dropped(example_dir, tmp_path, capsys):
    # 4 px blurs the example's source view far more than 2 fit iterations win back.
    out = tmp_path / "w.ply"
    code, stdout, _ = run(
        capsys, "compact", example_dir / "dense.ply", "--image", example_dir / "source.png",
        "--camera", example_dir / "camera.json", "--keep", "0.3", "--antialias", "4",
        "--fit-steps", "2", "-o", out, "--json",
    )  # fmt: skip
    assert code == 0
    rep = json.loads(stdout)
    assert rep["antialias_px"] == 0.0
    assert rep["antialias_dropped"] == (
        "the 4 px widening ended below the reduced set at the source view, so the reduced "
        "set was fitted without it"
    )
    sv = rep["source_view"]
    assert sv["psnr_output_vs_source"] >= sv["psnr_pruned_vs_source"]


def test_sharp_file_needs_no_camera_and_keeps_its_elements(tmp_path, capsys):
    n = 2 * 24 * 32
    gs = random_gaussians(n, k=0, header=sharp_header(n, 64, 48, 60.0))
    ply = tmp_path / "sharp.ply"
    write_gaussians(gs, ply)
    save_image(tmp_path / "src.png", np.random.default_rng(0).random((24, 32, 3)))
    code, out, _ = run(
        capsys, "compact", ply, "--image", tmp_path / "src.png", "--keep", "0.25", "--json"
    )
    assert code == 0
    rep = json.loads(out)
    assert rep["camera"] == "embedded" and rep["layout"] == "sharp"
    got = PlyData.read(str(tmp_path / "sharp.compact.ply"))
    assert list(got["frame"]["frame"]) == [1, n // 4]
    assert got["vertex"].count == n // 4
    assert [e.name for e in got.elements][1:] == [
        "extrinsic",
        "intrinsic",
        "image_size",
        "frame",
        "disparity",
        "color_space",
        "version",
    ]


def test_stats_shows_sharp_camera_and_grid(tmp_path, capsys):
    n = 2 * 768 * 768
    gs = random_gaussians(n, k=0, header=sharp_header(n, 1536, 1024, 1200.0))
    p = tmp_path / "sharp.ply"
    write_gaussians(gs, p)
    code, out, _ = run(capsys, "stats", p, "--json")
    (d,) = json.loads(out)["files"]
    assert code == 0 and d["layout_id"] == "sharp" and d["floats_per_gaussian"] == 14
    cam = d["camera"]
    assert (cam["width"], cam["height"], cam["fx"], cam["cx"], cam["cy"]) == (
        1536, 1024, 1200.0, 768.0, 512.0,
    )  # fmt: skip
    assert d["grid"] == {"name": "sharp", "K": 2, "H": 768, "W": 768}
    assert {e["name"]: e["count"] for e in d["elements"]}["intrinsic"] == 9


def test_projection_matches_pinhole_by_hand():
    w2c = np.eye(4)
    w2c[:3, 3] = [0.0, 0.0, 1.0]  # camera 1 m behind the world origin
    cam = Camera(100, 80, 50.0, 60.0, 50.0, 40.0, w2c)
    u, v, z = cam.project(np.array([[0.2, -0.1, 1.0], [0, 0, -2.0]]))
    # Point at camera depth 2: u = 50 * 0.2 / 2 + 50 = 55, v = 60 * -0.1 / 2 + 40 = 37.
    assert (u[0], v[0], z[0]) == pytest.approx((55.0, 37.0, 2.0))
    assert np.isnan(u[1]) and z[1] == -1.0


def test_manifest_runs_all_rows_and_reports_the_bad_one(example_dir, tmp_path, capsys):
    lines = [
        {
            "ply": str(example_dir / "dense.ply"),
            "image": str(example_dir / "source.png"),
            "camera": str(example_dir / "camera.json"),
            "output": str(tmp_path / "a.ply"),
            "keep": 0.5,
        },
        {
            "ply": str(tmp_path / "missing.ply"),
            "image": str(example_dir / "source.png"),
            "camera": str(example_dir / "camera.json"),
            "output": str(tmp_path / "b.ply"),
        },
        {
            "ply": str(example_dir / "dense.ply"),
            "image": str(example_dir / "source.png"),
            "camera": str(example_dir / "camera.json"),
            "output": str(tmp_path / "c.ply"),
            "keep": 0.25,
        },
    ]
    m = tmp_path / "m.jsonl"
    m.write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    code, out, _ = run(capsys, "compact", "--manifest", m, "--keep", "0.75", "--json")
    assert code == 1
    doc = json.loads(out)
    assert doc["failed"] == 1 and doc["scenes"] == 3
    assert [r["ok"] for r in doc["results"]] == [True, False, True]
    assert "no such file" in doc["results"][1]["error"]
    n = len(read_gaussians(example_dir / "dense.ply"))
    assert len(read_gaussians(tmp_path / "a.ply")) == n // 2
    assert len(read_gaussians(tmp_path / "c.ply")) == n // 4
    csv = tmp_path / "m.csv"
    csv.write_text(
        "ply,image,camera,output\n"
        f"{example_dir / 'dense.ply'},{example_dir / 'source.png'},"
        f"{example_dir / 'camera.json'},{tmp_path / 'd.ply'}\n"
    )
    assert run(capsys, "compact", "--manifest", csv, "--keep", "0.75", "--quiet")[0] == 0
    assert len(read_gaussians(tmp_path / "d.ply")) == int(0.75 * n)


def test_stats_json_counts_and_side_by_side(example_dir, tmp_path, capsys):
    gs = random_gaussians(200, k=3)
    gs.opacity_logits[:50] = -10.0  # sigmoid(-10) < 1/255
    gs.means[3, 1] = np.nan
    p = tmp_path / "s.ply"
    write_gaussians(gs, p)
    code, out, _ = run(capsys, "stats", p, "--json")
    assert code == 0
    (d,) = json.loads(out)["files"]
    assert d["gaussians"] == 200 and d["floats_per_gaussian"] == 23
    assert d["float32_bytes"] == 200 * 23 * 4 and d["file_bytes"] == p.stat().st_size
    assert d["layout"] == "INRIA SH degree 1"
    assert d["low_opacity_share"] == pytest.approx(0.25)
    assert d["parameters"]["y"]["nan"] == 1 and d["invalid_gaussians"] == 1
    assert sum(d["opacity_histogram"]["counts"]) == 200
    finite_y = np.delete(gs.means[:, 1], 3)
    assert d["parameters"]["y"]["median"] == pytest.approx(float(np.median(finite_y)))
    code, out, err = run(capsys, "stats", p, example_dir / "dense.ply")
    assert code == 0 and out == "" and "dense.ply" in err and "s.ply" in err
    code, out, _ = run(capsys, "stats", p, example_dir / "dense.ply", "--json")
    n_example = len(read_gaussians(example_dir / "dense.ply"))
    assert [f["gaussians"] for f in json.loads(out)["files"]] == [200, n_example]


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["stats", "{ply}"],
        ["compact", "{ply}", "--image", "{img}", "--camera", "{cam}", "--keep", "0.5", "-T", "0",
         "--fit-steps", "0", "-o", "{out}"],
        # The defaults: merge and the source-view fit, on the numpy kernels.
        ["compact", "{ply}", "--image", "{img}", "--camera", "{cam}", "--keep", "0.5",
         "--fit-steps", "3", "-o", "{out}"],
        ["render", "{ply}", "--camera", "{cam}", "-o", "{png}"],
        ["eval", "{scene}", "{ply}", "--json"],
        # Above the ratios where the bundled weights' default refines pruned sets: pruning
        # only, decided from the weights' metadata alone.
        ["compact", "{ply}", "--image", "{img}", "--camera", "{cam}", "--keep", "0.9",
         "--method", "prune", "--fit-steps", "0", "-o", "{out}"],
    ],
)  # fmt: skip
def test_torch_is_not_imported(example_dir, tmp_path, args):
    fill = {
        "ply": example_dir / "dense.ply",
        "img": example_dir / "source.png",
        "cam": example_dir / "camera.json",
        "out": tmp_path / "o.ply",
        "png": tmp_path / "o.png",
        "scene": example_dir,
    }
    argv = [a.format(**fill) for a in args]
    code = (
        "import sys\nfrom phgs_cli.cli import main\n"
        f"rc = main({argv!r})\n"
        "assert rc == 0, rc\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_compact_help_groups_its_options_in_panels(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "120")
    assert main(["compact", "--help"]) == 0
    out = capsys.readouterr().out
    titles = ["Input", "Reduction", "Fit", "Refiner", "Output", "Limits", "Batch (with --manifest)"]
    at = [out.find(f"─ {t} ─") for t in titles]
    assert all(i >= 0 for i in at) and at == sorted(at), dict(zip(titles, at, strict=True))
    # Each option in its own group's panel: the text between two panel titles.
    panels = dict(zip(titles, [out[a:b] for a, b in zip(at, [*at[1:], len(out)], strict=True)],
                      strict=True))  # fmt: skip
    expect = {
        "Input": ["--image", "--camera"],
        "Reduction": ["--keep", "--count", "--max-mb", "--method", "--score", "--seed"],
        "Fit": ["--fit-steps", "--fit-views", "--antialias", "--footprint"],
        "Refiner": ["--refine-steps", "--weights", "--refine-size", "--eps2d", "--check"],
        "Output": ["--output", "--format", "--spz-version", "--ply-format", "--sh-degree",
                   "--drop-normals", "--report", "--json", "--quiet", "--force"],
        "Limits": ["--max-megapixels", "--drop-invalid"],
        "Batch (with --manifest)": ["--manifest", "--workers", "--scheduler", "--skip-existing",
                                    "--results"],
    }  # fmt: skip
    for title, flags in expect.items():
        for flag in flags:
            assert f"{flag} " in panels[title], (title, flag)
