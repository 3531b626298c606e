"""``phgs compact`` at every kind of source view: no photo, several views, a trained scene's
cameras, derived cameras, and every combination of inputs that does not fit together."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from helpers import make_set, run

from phgs_cli.io.camera import load_camera, save_camera
from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.views import camera_centre


@pytest.fixture
def room(tmp_path, example_dir):
    """The example scene (a per-pixel grid file without embedded camera) in a folder."""
    for name in ("source.png", "camera.json", "dense.ply"):
        shutil.copy(example_dir / name, tmp_path / name)
    return tmp_path


def moved(cam, dx):
    """``cam`` moved ``dx`` along its own x axis."""
    w2c = np.array(cam.world_to_camera, dtype=np.float64)
    w2c[0, 3] -= dx
    return replace(cam, world_to_camera=w2c)


def compact(capsys, ply, *args):
    code, out, err = run(capsys, "compact", ply, "--keep", "0.25", "--json", "--force", *args)
    return code, (json.loads(out) if code == 0 else None), err


def test_no_image_fits_the_dense_render_at_the_given_camera(capsys, room):
    code, rep, err = compact(capsys, room / "dense.ply", "--camera", room / "camera.json")
    assert code == 0, err
    assert rep["image"] is None and rep["source_target"] == "dense render"
    assert rep["camera"] == str(room / "camera.json")
    assert rep["source_views"] == [{"origin": "--camera camera.json", "target": "dense render"}]
    assert rep["fit_views"] == 3  # the source view and two beside it, as with a photo
    sv = rep["source_view"]
    assert "psnr_dense_vs_source" not in sv  # the dense render is the target itself
    assert sv["psnr_output_vs_source"] == pytest.approx(sv["psnr_output_vs_dense"])
    assert sv["psnr_output_vs_source"] > sv["psnr_pruned_vs_source"]  # the fit helped
    n = len(read_gaussians(room / "dense.ply"))
    assert len(read_gaussians(room / "dense.compact.ply")) == n // 4


def test_without_a_photo_the_check_reuses_the_source_views_dense_render(capsys, room,
                                                                         monkeypatch):  # fmt: skip
    # The source view's target is the dense set's render there; the check compares with it
    # instead of rendering the dense set a second time, and reports the same figures.
    import phgs_cli.raster.numpy_api as api

    n = len(read_gaussians(room / "dense.ply"))
    sizes = []
    plain = api.render_image

    def counted(gs, *a, **k):
        sizes.append(len(gs))
        return plain(gs, *a, **k)

    monkeypatch.setattr(api, "render_image", counted)
    code, rep, err = compact(capsys, room / "dense.ply", "--camera", room / "camera.json")
    assert code == 0, err
    assert n not in sizes and sizes  # the reduced set was rendered, the dense one not
    sv = rep["source_view"]
    assert sv["psnr_output_vs_source"] == sv["psnr_output_vs_dense"]
    # With the photo the check takes the dense render the fit made beside its dense
    # targets, and reports what rendering the dense set on its own gives.
    sizes.clear()
    code, rep, err = compact(capsys, room / "dense.ply", "--camera", room / "camera.json",
                             "--image", room / "source.png")  # fmt: skip
    assert code == 0, err
    assert n not in sizes and sizes
    from phgs_cli.evaluate.metrics import psnr
    from phgs_cli.io.image import load_image

    photo = load_image(room / "source.png")
    assert rep["source_view"]["view_size"] == [photo.shape[1], photo.shape[0]]
    alone = plain(read_gaussians(room / "dense.ply"), load_camera(room / "camera.json"),
                  rep["eps2d"])  # fmt: skip
    assert rep["source_view"]["psnr_dense_vs_source"] == psnr(alone, photo, crop=0.0)


def test_no_image_no_camera_derives_the_grid_camera(capsys, room):
    code, rep, err = compact(capsys, room / "dense.ply")
    assert code == 0, err
    assert rep["views_source"] == "grid" and rep["camera"] == "grid camera"
    assert rep["source_target"] == "dense render"
    assert "per-pixel grid" in rep["view_notes"][0]
    # The grid's camera is the example's focal length over its padded grid.
    cam = load_camera(room / "camera.json")
    assert f"at fx {cam.fx:.4g}" in rep["view_notes"][0]
    w, h = rep["source_view"]["view_size"]
    assert w > cam.width and h > cam.height


def test_a_file_without_any_view_is_merged_without_a_fit(capsys, tmp_path):
    gs = make_set(np.zeros((10, 3)) + [0, 0, 2], np.full((10, 3), -3.0), [0.5] * 10,
                  np.zeros((10, 3)))  # fmt: skip
    write_gaussians(gs, tmp_path / "tiny.ply")
    code, out, err = run(capsys, "compact", tmp_path / "tiny.ply", "--keep", "0.5")
    assert code == 0
    line = [x for x in err.splitlines() if x.startswith("phgs: warning:")]
    assert line == [
        "phgs: warning: no source view (only 10 Gaussians with finite centres (at least 16 "
        "needed)): merged without a fit"
    ]
    assert len(read_gaussians(tmp_path / "tiny.compact.ply")) == 5
    code, rep, _ = compact(capsys, tmp_path / "tiny.ply", "-o", tmp_path / "b.ply")
    assert rep["views_source"] == "none" and rep["source_views"] == []
    assert "fit_step_kept" not in rep and "source_view" not in rep


def test_two_image_camera_pairs_are_two_source_views(capsys, room):
    cam = load_camera(room / "camera.json")
    save_camera(moved(cam, 0.05), room / "b.json")
    code, rep, err = compact(
        capsys, room / "dense.ply", "--image", room / "source.png", "--camera",
        room / "camera.json", "--camera", room / "b.json",
    )  # fmt: skip
    assert code == 2 and "1 --image but 2 --camera" in err
    code, rep, err = compact(
        capsys, room / "dense.ply", "--image", room / "source.png", "--camera",
        room / "camera.json", "--image", room / "source.png", "--camera", room / "b.json",
    )  # fmt: skip
    assert code == 0, err
    assert [v["origin"] for v in rep["source_views"]] == [
        "view 1: --image source.png --camera camera.json",
        "view 2: --image source.png --camera b.json",
    ]
    assert rep["source_target"] == "per view" and rep["fit_views"] == 2  # no views beside
    assert len(rep["fit_source_views_psnr"]) == 2
    given = np.mean([10 ** (-a / 10) for a, _ in rep["fit_source_views_psnr"]])
    written = np.mean([10 ** (-b / 10) for _, b in rep["fit_source_views_psnr"]])
    assert written <= given  # never worse than unfitted over the source views


def test_a_views_file_mixes_photos_and_dense_renders(capsys, room):
    cam = load_camera(room / "camera.json")
    doc = {"views": [
        {"image": "source.png", "camera": "camera.json"},
        {"camera": moved(cam, -0.05).to_dict()},
    ]}  # fmt: skip
    (room / "views.json").write_text(json.dumps(doc))
    code, rep, err = compact(capsys, room / "dense.ply", "--views", room / "views.json")
    assert code == 0, err
    assert [v["target"] for v in rep["source_views"]] == ["image", "dense render"]
    assert rep["source_views"][1]["origin"] == "views.json #1 inline camera"
    assert rep["image"] == str(room / "source.png") and rep["views_source"] == "views-file"


def test_trained_cameras_with_and_without_their_photos(capsys, room):
    cam = load_camera(room / "camera.json")
    entries = []
    for i, dx in enumerate((0.0, 0.04, -0.04)):
        c = moved(cam, dx)
        w2c = np.asarray(c.world_to_camera)
        entries.append({"id": i, "img_name": f"{i:05d}", "width": cam.width,
                        "height": cam.height, "fx": cam.fx, "fy": cam.fy,
                        "position": camera_centre(c).tolist(),
                        "rotation": w2c[:3, :3].T.tolist()})  # fmt: skip
    (room / "cameras.json").write_text(json.dumps(entries))
    code, rep, err = compact(capsys, room / "dense.ply", "--cameras", room / "cameras.json")
    assert code == 0, err
    assert rep["views_source"] == "inria" and len(rep["source_views"]) == 3
    assert {v["target"] for v in rep["source_views"]} == {"dense render"}
    (room / "photos").mkdir()
    shutil.copy(room / "source.png", room / "photos" / "00000.png")
    code, rep, err = compact(
        capsys, room / "dense.ply", "--cameras", room / "cameras.json", "--images",
        room / "photos", "-o", room / "b.ply",
    )  # fmt: skip
    assert code == 0, err
    assert [v["target"] for v in rep["source_views"]] == ["image", "dense render", "dense render"]
    assert f"photos: 1 of 3 found in {room / 'photos'}" in rep["view_notes"]


def test_an_object_without_cameras_gets_orbit_views(capsys, tmp_path):
    rng = np.random.default_rng(0)
    n = 3000
    t, p = rng.uniform(0, 2 * np.pi, (2, n))
    r = 1.0 + 0.3 * np.cos(p)
    means = np.stack([r * np.cos(t), r * np.sin(t), 0.3 * np.sin(p)], axis=1) + [0, 0, 5]
    gs = make_set(means, np.full((n, 3), -3.0), rng.uniform(0.3, 0.9, n).tolist(),
                  rng.uniform(0, 1, (n, 3)))  # fmt: skip
    write_gaussians(gs, tmp_path / "donut.ply")
    code, rep, err = compact(capsys, tmp_path / "donut.ply", "--refine-size", "64")
    assert code == 0, err
    k = 6  # docs/views.md: 6 orbit cameras
    assert rep["views_source"] == "orbit" and len(rep["source_views"]) == k
    assert rep["source_views"][0]["origin"] == f"orbit view 1/{k}"
    assert rep["fit_views"] == k and len(rep["fit_source_views_psnr"]) == k
    assert rep["antialias_px"] == 0.0  # several source views: no widening
    assert rep["source_view"]["view_size"] == [64, 64]


# ---- inputs that do not fit together: one line, exit 2, nothing written ------------------------


def _bad_cases(room):
    cam = room / "camera.json"
    img = room / "source.png"
    (room / "views.json").write_text(json.dumps([{"image": "source.png", "camera": "camera.json"}]))
    (room / "cameras.json").write_text("[]")
    one = {"id": 0, "img_name": "frame7", "width": 96, "height": 64, "fx": 80.0, "fy": 80.0,
           "position": [0.0, 0.0, 0.0], "rotation": np.eye(3).tolist()}  # fmt: skip
    (room / "trained.json").write_text(json.dumps([one]))
    (room / "photos").mkdir(exist_ok=True)
    (room / "folder.json").mkdir(exist_ok=True)
    (room / "square.json").write_text(
        json.dumps({"width": 100, "height": 100, "fx": 90, "fy": 90, "cx": 50, "cy": 50})
    )
    (room / "square_views.json").write_text(
        json.dumps([{"image": "source.png", "camera": "square.json"}])
    )
    return {
        "image without camera, none embedded": (
            ["--image", img],
            f"{room / 'dense.ply'}: the file embeds no camera: pass --camera CAM.json",
        ),
        "two images one camera": (
            ["--image", img, "--image", img, "--camera", cam],
            "2 --image but 1 --camera: give one --camera per --image, in the same order (or "
            "list the views in a --views file)",
        ),
        "two images no camera": (
            ["--image", img, "--image", img],
            "2 --image but no --camera: several source views need one --camera each, in the "
            "same order (or list them in a --views file)",
        ),
        "views with image": (
            ["--views", room / "views.json", "--image", img],
            f"{room / 'views.json'}: --views lists the source views: give no --image or "
            "--camera with it",
        ),
        "views with camera": (
            ["--views", room / "views.json", "--camera", cam],
            f"{room / 'views.json'}: --views lists the source views: give no --image or "
            "--camera with it",
        ),
        "cameras with image": (
            ["--cameras", room / "cameras.json", "--image", img],
            f"{room / 'cameras.json'}: --cameras gives the source cameras: give their photos "
            "with --images DIR, not --image or --camera",
        ),
        "views with cameras": (
            ["--views", room / "views.json", "--cameras", room / "cameras.json"],
            f"{room / 'views.json'}: give --views or --cameras, not both",
        ),
        "images without cameras": (
            ["--images", room / "photos"],
            f"{room / 'photos'}: --images DIR needs --cameras: it finds each camera's photo by "
            "the name the cameras file gives",
        ),
        "images folder missing": (
            ["--cameras", room / "cameras.json", "--images", room / "nope"],
            f"{room / 'nope'}: --images: no such folder",
        ),
        "images folder without their photos": (
            ["--cameras", room / "trained.json", "--images", room / "photos"],
            f"{room / 'photos'}: --images: none of the 1 cameras' image names (such as "
            "'frame7') match an image file (.png, .jpg, .jpeg, ...) in this folder",
        ),
        "missing camera file": (
            ["--camera", room / "gone.json"],
            f"{room / 'gone.json'}: --camera: no such camera file",
        ),
        "unreadable camera file": (
            ["--camera", room / "folder.json"],
            f"{room / 'folder.json'}: --camera: not a file",
        ),
        "missing views file": (
            ["--views", room / "gone.json"],
            f"{room / 'gone.json'}: --views: no such file",
        ),
        "missing cameras file": (
            ["--cameras", room / "gone.json"],
            f"{room / 'gone.json'}: --cameras: no such file or folder",
        ),
        "aspect mismatch": (
            ["--image", img, "--camera", room / "square.json"],
            f"{room / 'square.json'}: image is 96x64 but the camera is 100x100: aspect ratios "
            "differ (1.5000 vs 1.0000)",
        ),
        "aspect mismatch in a views file": (
            ["--views", room / "square_views.json"],
            f"{room / 'source.png'}: image is 96x64 but the camera is 100x100: aspect ratios "
            "differ (1.5000 vs 1.0000)",
        ),
    }


BAD = [
    "image without camera, none embedded", "two images one camera", "two images no camera",
    "views with image", "views with camera", "cameras with image", "views with cameras",
    "images without cameras", "images folder missing", "images folder without their photos",
    "missing camera file",
    "unreadable camera file", "missing views file", "missing cameras file", "aspect mismatch",
    "aspect mismatch in a views file",
]  # fmt: skip


@pytest.mark.parametrize("case", BAD)
def test_inputs_that_do_not_fit_together(capsys, room, case):
    args, message = _bad_cases(room)[case]
    code, out, err = run(capsys, "compact", room / "dense.ply", "--keep", "0.25", *args)
    assert (code, out) == (2, "")
    assert err == f"phgs: {message}\n"
    assert not (room / "dense.compact.ply").exists()
