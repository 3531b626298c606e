"""``phgs eval`` / ``phgs_cli.evaluate`` on hand-made scene folders, and ``phgs synth``."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phgs_cli.cli import main
from phgs_cli.evaluate import evaluate, evaluate_many, lpips_status
from phgs_cli.gaussians import SH_C0, GaussianSet
from phgs_cli.io.camera import Camera, save_camera
from phgs_cli.io.image import save_image
from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.raster import render_image as render

CAM = Camera(48, 32, 40.0, 40.0, 24.0, 16.0)


def _gaussians(n=60, z=3.0, seed=0) -> GaussianSet:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.2, 1.2, (n, 2)) * [1.0, 0.7]
    means = np.concatenate([xy, np.full((n, 1), z)], 1).astype(np.float32)
    return GaussianSet(
        means=means,
        quats=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
        log_scales=np.full((n, 3), np.log(0.15), np.float32),
        opacity_logits=np.full(n, 2.0, np.float32),
        sh_dc=((rng.uniform(0.2, 0.8, (n, 3)) - 0.5) / SH_C0).astype(np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


def _scene(tmp_path, gs, images=None, n_views=2):
    """A scene folder whose targets are the given images (default: renders of ``gs``)."""
    (tmp_path / "targets").mkdir(parents=True)
    save_image(tmp_path / "source.png", render(gs, CAM))
    save_camera(CAM, tmp_path / "camera.json")
    for i in range(n_views):
        w2c = np.eye(4)
        w2c[0, 3] = 0.1 * i
        cam = Camera(CAM.width, CAM.height, CAM.fx, CAM.fy, CAM.cx, CAM.cy, w2c)
        img = render(gs, cam) if images is None else images[i]
        save_image(tmp_path / "targets" / f"{i:02d}.png", img)
        save_camera(cam, tmp_path / "targets" / f"{i:02d}.json")
    write_gaussians(gs, tmp_path / "dense.ply")
    return tmp_path


def test_own_render_scores_near_perfect(tmp_path):
    gs = _gaussians()
    d = _scene(tmp_path, gs)
    doc = evaluate([d / "dense.ply"], d)
    res = doc["results"][0]
    # Targets are 8-bit renders: every error is at most half a step, PSNR >= 20 log10(510).
    assert res["psnr"] >= 20 * math.log10(510) - 1e-6
    assert res["ssim"] > 0.999
    assert res["gaussians"] == 60 and res["float32_bytes"] == 60 * 14 * 4
    assert res["file_bytes"] == (d / "dense.ply").stat().st_size
    assert doc["views"] == ["00", "01"]


def test_known_psnr_against_constant_target(tmp_path):
    gs = _gaussians(z=-3.0)  # behind the camera: renders pure black background
    grey = np.full((CAM.height, CAM.width, 3), 51 / 255)
    d = _scene(tmp_path, gs, images=[grey, grey])
    res = evaluate([d / "dense.ply"], d)["results"][0]
    # Black vs 51/255 everywhere: PSNR = 20 log10(255 / 51) = 13.979 dB.
    assert res["psnr"] == pytest.approx(20 * math.log10(5), abs=1e-4)
    # Flat images: SSIM = C1 / (b^2 + C1) with b = 0.2, C1 = 1e-4.
    assert res["ssim"] == pytest.approx(1e-4 / (0.04 + 1e-4), rel=1e-3)


def test_lpips_reported_unavailable_not_invented(tmp_path):
    available, detail = lpips_status()
    d = _scene(tmp_path, _gaussians())
    doc = evaluate([d / "dense.ply"], d)
    assert doc["lpips"]["available"] is available and doc["lpips"]["detail"] == detail
    if not available:
        assert doc["results"][0]["lpips"] is None


def test_manifest_averages_over_scenes(tmp_path):
    a = _scene(tmp_path / "a", _gaussians(seed=1))
    b = _scene(tmp_path / "b", _gaussians(z=-3.0), images=[np.full((32, 48, 3), 0.2)] * 2)
    (tmp_path / "manifest.json").write_text(json.dumps({"scenes": ["a", "b"]}))
    doc = evaluate_many(tmp_path / "manifest.json", ["dense.ply"])
    per = [s["results"][0]["psnr"] for s in doc["scenes"]]
    assert doc["summary"][0]["psnr"] == pytest.approx(np.mean(per))
    assert doc["summary"][0]["scenes"] == 2
    assert a.exists() and b.exists()


def test_cli_synth_then_eval(tmp_path, capsys):
    out = tmp_path / "bench"
    code = main(
        [
            "synth",
            str(out),
            "--scenes",
            "2",
            "--split",
            "test",
            "--size",
            "32x48",
            "--fit-steps",
            "0",
            "--json",
        ]
    )
    cap = capsys.readouterr()
    assert code == 0
    doc = json.loads(cap.out)
    assert [s["name"] for s in doc["scenes"]] == ["test_20000", "test_20001"]
    assert (out / "test_20001" / "targets" / "03.png").exists()
    # Refused without --force, before any work.
    assert main(["synth", str(out), "--scenes", "1", "--split", "test", "--size", "32x48"]) == 1
    capsys.readouterr()
    code = main(["eval", str(out / "manifest.json"), "dense.ply", "--json"])
    cap = capsys.readouterr()
    assert code == 0
    ev = json.loads(cap.out)
    assert ev["summary"][0]["scenes"] == 2 and 5 < ev["summary"][0]["psnr"] < 60
    code = main(["eval", str(out / "test_20000"), str(out / "test_20000" / "dense.ply")])
    assert code == 0 and "PSNR" in capsys.readouterr().err


def test_cli_synth_views_writes_views_json_for_compact(tmp_path, capsys):
    out = tmp_path / "two"
    args = ["synth", str(out), "--split", "test", "--size", "32x48", "--fit-steps", "0"]
    assert main([*args, "--views", "2", "--targets", "2", "--quiet"]) == 0
    scene = out / "test_20000"
    doc = json.loads((scene / "views.json").read_text())
    assert [v["image"] for v in doc["views"]] == ["source.png", "views/01.png"]
    assert json.loads((out / "manifest.json").read_text())["views"] == 2
    code = main(["compact", str(scene / "dense.ply"), "--keep", "0.25", "--views",
                 str(scene / "views.json"), "-o", str(tmp_path / "c.ply"), "--quiet"])  # fmt: skip
    assert code == 0
    assert len(read_gaussians(tmp_path / "c.ply")) == len(read_gaussians(scene / "dense.ply")) // 4


def test_cli_rejects_bad_size(tmp_path, capsys):
    assert main(["synth", str(tmp_path), "--size", "big"]) == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["--family", "odd"], "--family 'odd': expected one of preset, varied, wide"),
        (
            ["--family", "wide", "--preset", "sharp"],
            "--family wide simulates Flash3D-layout files only (--preset flash3d)",
        ),
        (
            ["--family", "varied", "--preset", "sharp"],
            "--family varied simulates Flash3D-layout files only (--preset flash3d)",
        ),
        (["--views", "0"], "--views must be at least 1"),
        (
            ["--views", "2", "--preset", "sharp"],
            "--views above 1 needs --preset flash3d and --family preset",
        ),
        (
            ["--views", "2", "--family", "varied"],
            "--views above 1 needs --preset flash3d and --family preset",
        ),
    ],
)
def test_cli_rejects_a_family_it_cannot_make(tmp_path, capsys, args, message):
    out = tmp_path / "s"
    assert main(["synth", str(out), "--scenes", "1", *args]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == f"phgs: {message}\n"
    assert not out.exists()


def test_eval_reports_each_files_format_and_bytes(example_dir, tmp_path):
    from phgs_cli.io.formats import write_any
    from phgs_cli.io.ply import read_gaussians

    gs = read_gaussians(example_dir / "dense.ply").subset(np.arange(0, 40960, 4))
    files = [tmp_path / "s.spz", tmp_path / "s.compressed.ply", tmp_path / "s.ply"]
    for f in files:
        write_any(gs, f)
    doc = evaluate_many(example_dir, [str(f) for f in files])
    got = {Path(r["ply"]).name: r for r in doc["summary"]}
    assert [got[f.name]["format"] for f in files] == ["spz", "compressed.ply", "ply"]
    for f in files:
        assert got[f.name]["file_bytes"] == f.stat().st_size
        assert got[f.name]["bytes_per_gaussian"] == f.stat().st_size / len(gs)
    # The same set in three formats scores within each format's quantisation.
    assert max(r["psnr"] for r in got.values()) - min(r["psnr"] for r in got.values()) < 0.5
