"""``phgs render``: images, depth, comparison sheets."""

from __future__ import annotations

import json

import numpy as np

from phgs_cli.cli import main
from phgs_cli.io.camera import load_camera
from phgs_cli.io.image import load_image


def run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_render_matches_the_library_render(example_dir, tmp_path, capsys):
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.raster import render_image as render

    cam_path = example_dir / "targets" / "00.json"
    out = tmp_path / "r.png"
    code, stdout, _ = run(capsys, "render", example_dir / "dense.ply", "-c", cam_path, "-o", out,
                          "--depth", "--alpha", "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(stdout)
    cam = load_camera(cam_path)
    img = load_image(out)
    assert img.shape == (cam.height, cam.width, 3)
    ref = render(read_gaussians(example_dir / "dense.ply"), cam)
    # 8-bit quantisation is the only difference.
    assert np.abs(img - ref).max() <= 0.5 / 255 + 1e-6
    assert load_image(tmp_path / "r.depth.png").shape == img.shape
    assert doc["depth"].endswith("r.depth.png") and doc["alpha"].endswith("r.alpha.png")
    code, _, err = run(capsys, "render", example_dir / "dense.ply", "-c", cam_path, "-o", out)
    assert code == 1 and "output exists" in err


def test_compare_sheet_reports_psnr_between_renders(example_dir, tmp_path, capsys):
    from phgs_cli.evaluate.metrics import psnr
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.raster import render_image as render

    small = tmp_path / "small.ply"
    assert run(capsys, "compact", example_dir / "dense.ply", "-i", example_dir / "source.png",
               "-c", example_dir / "camera.json", "--keep", "0.3", "-o", small)[0] == 0  # fmt: skip
    cam_path = example_dir / "targets" / "01.json"
    sheet = tmp_path / "sheet.png"
    code, stdout, _ = run(capsys, "render", example_dir / "dense.ply", "-c", cam_path,
                          "--compare", small, "-o", sheet, "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(stdout)
    cam = load_camera(cam_path)
    a = render(read_gaussians(example_dir / "dense.ply"), cam)
    b = render(read_gaussians(small), cam)
    assert doc["psnr"] == psnr(b, a, crop=0.0)
    assert doc["compare_gaussians"] == len(read_gaussians(small))
    img = load_image(sheet)
    assert img.shape[1] == 3 * cam.width and img.shape[0] > cam.height
    # Self-comparison: identical renders, infinite PSNR, reported as null in strict JSON.
    code, stdout, _ = run(capsys, "render", small, "-c", cam_path, "--compare", small,
                          "-o", tmp_path / "self.png", "--json")  # fmt: skip
    assert code == 0 and json.loads(stdout)["psnr"] is None


def test_render_needs_a_camera(example_dir, capsys):
    code, _, err = run(capsys, "render", example_dir / "dense.ply")
    assert code == 1
    assert (
        err
        == f"phgs: {example_dir / 'dense.ply'}: the file embeds no camera: pass --camera CAM.json\n"
    )
