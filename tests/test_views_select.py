"""Choosing and completing source views (phgs_cli.views): the spread-out subset, photos found
by name, repeated --image/--camera, and views files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phgs_cli.errors import CameraError, UsageError
from phgs_cli.io.camera import Camera, save_camera
from phgs_cli.views import (
    SourceView,
    Views,
    attach_images,
    load_views_file,
    look_at,
    pair_args,
    spread_indices,
    spread_subset,
    views_from_args,
)

CAM = Camera(40, 30, 50.0, 50.0, 20.0, 15.0)


def ring(n: int, radius: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` cameras evenly on a circle in the xz plane, looking at its centre."""
    t = 2 * np.pi * np.arange(n) / n
    centres = radius * np.stack([np.cos(t), np.zeros(n), np.sin(t)], axis=1)
    return centres, -centres / radius


def as_views(centres: np.ndarray, targets: np.ndarray) -> Views:
    views = []
    for i, (c, t) in enumerate(zip(centres, targets, strict=True)):
        w2c = look_at(c, t, np.array([0.0, -1.0, 0.0]))
        views.append(SourceView(Camera(40, 30, 50, 50, 20, 15, w2c), None, f"cam {i}", f"{i}"))
    return Views(views, "test")


# ---- subset ----------------------------------------------------------------------------------


def test_spread_on_a_ring_picks_cameras_a_quarter_turn_apart():
    centres, dirs = ring(12)
    picks = spread_indices(centres, dirs, 4)
    assert len(set(picks)) == 4
    steps = sorted(np.diff(sorted(picks)).tolist() + [12 - max(picks) + min(picks)])
    assert steps == [3, 3, 3, 3]


def test_spread_on_a_line_starts_in_the_middle_then_takes_the_ends():
    centres = np.stack([np.arange(11.0), np.zeros(11), np.zeros(11)], axis=1)
    dirs = np.tile([0.0, 0.0, 1.0], (11, 1))
    picks = spread_indices(centres, dirs, 3)
    assert picks[0] == 5 and set(picks) == {0, 5, 10}
    # The prefix property: the first two of three are what k = 2 picks.
    assert spread_indices(centres, dirs, 2) == picks[:2]


def test_spread_ignores_the_scene_units():
    centres, dirs = ring(30)
    centres = centres + np.array([0.0, 0.3, 0.0]) * np.sin(np.arange(30))[:, None]
    assert spread_indices(centres, dirs, 5) == spread_indices(1000.0 * centres + 7.0, dirs, 5)


def test_spread_of_a_panorama_uses_directions_and_skips_duplicates():
    dirs = np.concatenate([np.eye(3), -np.eye(3), np.eye(3)])  # the last three repeat
    centres = np.zeros((9, 3))
    picks = spread_indices(centres, dirs, 10)
    assert len(picks) == 6
    assert {tuple(dirs[i]) for i in picks} == {
        tuple(d) for d in np.concatenate([np.eye(3), -np.eye(3)])
    }


def test_spread_subset_keeps_file_order_and_says_what_it_did():
    centres, dirs = ring(20)
    views = as_views(centres, np.zeros_like(centres))
    sub = spread_subset(views, 5)
    assert len(sub) == 5
    names = [int(v.name) for v in sub]
    assert names == sorted(names)
    assert sub.notes[-1].startswith("5 of 20 cameras used, spread out by farthest-point sampling")
    # Each pick's direction is what look_at was given: towards the ring's centre.
    for v in sub:
        assert np.allclose(v.direction, -v.centre / 3.0)
    assert spread_subset(views, 20) is views


# ---- photos by name --------------------------------------------------------------------------


def touch(folder: Path, *names: str) -> None:
    for n in names:
        p = folder / n
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"not decoded")


def named(*names: str) -> Views:
    return Views([SourceView(CAM, None, f"cam {n}", n) for n in names], "test")


def test_attach_images_rules(tmp_path):
    touch(tmp_path, "00001.png", "00002.jpg", "IMG_7.PNG", "frame.0003.jpg", "sub/a.jpg", "b.png",
          "dup.png", "dup.jpg", "notes.txt", "00009.txt")  # fmt: skip
    views = named("00001", "00002.png", "img_7", "frame", "sub/a.jpg", "other/b.png", "dup",
                  "missing", "00009")  # fmt: skip
    out = attach_images(views, tmp_path)
    found = [None if v.image is None else v.image.relative_to(tmp_path).as_posix() for v in out]
    assert found == ["00001.png", "00002.jpg", "IMG_7.PNG", "frame.0003.jpg", "sub/a.jpg",
                     "b.png", None, None, None]  # fmt: skip
    assert out.notes == (
        f"photos: 6 of 9 found in {tmp_path}",
        "2 cameras have no photo there ('missing', '00009'): fitted to the dense render instead",
        "1 camera matches several files ('dup'): fitted to the dense render instead",
    )


def test_attach_images_none_matching_is_an_error(tmp_path):
    touch(tmp_path, "x.png")
    with pytest.raises(
        UsageError, match=r"none of the 2 cameras' image names \(such as 'a', 'b'\)"
    ):
        attach_images(named("a", "b"), tmp_path)
    with pytest.raises(UsageError, match="--images: no such folder"):
        attach_images(named("a"), tmp_path / "nope")
    with pytest.raises(UsageError, match="--images: not a folder"):
        attach_images(named("a"), tmp_path / "x.png")


def test_attach_images_real_frames(shared_data):
    folder = shared_data / "slambook2_rgbd5" / "color"
    if not folder.is_dir():
        pytest.skip("slambook2_rgbd5 is not in shared/data")
    out = attach_images(named("1", "3", "5", "6"), folder)
    assert [None if v.image is None else v.image.name for v in out] == [
        "1.png",
        "3.png",
        "5.png",
        None,
    ]


# ---- --image / --camera pairs --------------------------------------------------------------


def test_pair_args_rules():
    assert pair_args(["a.png", "b.png"], ["a.json", "b.json"]) == [
        (Path("a.png"), Path("a.json")), (Path("b.png"), Path("b.json"))]  # fmt: skip
    assert pair_args(["a.png"], []) == [(Path("a.png"), None)]
    assert pair_args([], ["a.json", "b.json"]) == [(None, Path("a.json")), (None, Path("b.json"))]
    assert pair_args([], []) == []
    with pytest.raises(UsageError, match="2 --image but no --camera"):
        pair_args(["a.png", "b.png"], [])
    with pytest.raises(UsageError, match="3 --image but 2 --camera: give one --camera per --image"):
        pair_args(["a", "b", "c"], ["x", "y"])


def test_views_from_args_loads_cameras_and_checks_files(tmp_path):
    touch(tmp_path, "a.png", "b.png")
    w2c = np.eye(4)
    w2c[0, 3] = -1.0  # the camera one unit along world +x
    moved = Camera(40, 30, 50, 50, 20, 15, w2c)
    save_camera(CAM, tmp_path / "a.json")
    save_camera(moved, tmp_path / "b.json")
    views = views_from_args(
        [tmp_path / "a.png", tmp_path / "b.png"], [tmp_path / "a.json", tmp_path / "b.json"]
    )
    assert [v.image.name for v in views] == ["a.png", "b.png"]
    assert np.allclose(views[1].centre, [1, 0, 0])
    assert [v.origin for v in views] == ["view 1: --image a.png --camera a.json",
                                         "view 2: --image b.png --camera b.json"]  # fmt: skip
    with pytest.raises(UsageError, match="--image: no such image file"):
        views_from_args([tmp_path / "c.png"], [tmp_path / "a.json"])
    with pytest.raises(UsageError, match="--camera: no such camera file"):
        views_from_args([tmp_path / "a.png"], [tmp_path / "c.json"])
    (tmp_path / "bad.json").write_text('{"width": 4}')
    with pytest.raises(CameraError, match="camera is missing"):
        views_from_args([tmp_path / "a.png"], [tmp_path / "bad.json"])
    with pytest.raises(UsageError, match="--image without --camera"):
        views_from_args([tmp_path / "a.png"], [])
    (lone,) = views_from_args([tmp_path / "a.png"], [], default_camera=lambda p: CAM)
    assert lone.camera is CAM and lone.origin == "--image a.png"


# ---- views files -----------------------------------------------------------------------------


def test_views_file_paths_are_relative_to_it(tmp_path):
    d = tmp_path / "scene"
    touch(d, "img/0.png", "img/1.png")
    save_camera(CAM, d / "cam0.json")
    inline = CAM.to_dict() | {"fx": 80.0}
    (d / "views.json").write_text(json.dumps({"views": [
        {"image": "img/0.png", "camera": "cam0.json"},
        {"image": "img/1.png", "camera": inline},
        {"camera": "cam0.json"},
    ]}))  # fmt: skip
    views = load_views_file(d / "views.json")
    assert [v.image for v in views] == [d / "img/0.png", d / "img/1.png", None]
    assert [v.camera.fx for v in views] == [50, 80, 50]
    assert views[1].origin == "views.json #1 1.png @ inline camera"
    assert views.source == "views-file"


@pytest.mark.parametrize(
    "data, error, message",
    [
        ({"a": 1}, UsageError, r"expected a JSON list"),
        ([], UsageError, r"lists no views"),
        ([{"image": "0.png"}], UsageError, r"entry 0: no camera"),
        ([{"camera": "cam0.json"}, {"imgae": "0.png", "camera": "cam0.json"}], UsageError,
         r"entry 1: unknown key 'imgae'"),
        ([{"image": "gone.png", "camera": "cam0.json"}], UsageError,
         r"entry 0: no such image file 'gone.png'"),
        ([{"image": "0.png", "camera": "gone.json"}], UsageError,
         r"entry 0: no such camera file 'gone.json'"),
        ([{"camera": 3}], UsageError, r"entry 0: camera must be a camera file"),
        ([{"camera": {"width": 4}}], CameraError, r"entry 0: camera is missing height"),
        ([{"camera": "bad.json"}], CameraError, r"bad.json: camera is missing"),
    ],
)  # fmt: skip
def test_views_file_errors(tmp_path, data, error, message):
    touch(tmp_path, "0.png")
    save_camera(CAM, tmp_path / "cam0.json")
    (tmp_path / "bad.json").write_text('{"width": 4}')
    (tmp_path / "views.json").write_text(json.dumps(data))
    with pytest.raises(error, match=message):
        load_views_file(tmp_path / "views.json")


def test_views_file_missing_or_not_json(tmp_path):
    with pytest.raises(UsageError, match="--views: no such file"):
        load_views_file(tmp_path / "views.json")
    (tmp_path / "views.json").write_text("[{")
    with pytest.raises(UsageError, match="--views: not valid JSON"):
        load_views_file(tmp_path / "views.json")


def test_look_at_puts_the_target_on_the_axis_and_up_up():
    eye, target = np.array([1.0, 2.0, 3.0]), np.array([4.0, 2.0, 7.0])
    cam = Camera(40, 30, 50, 50, 20, 15, look_at(eye, target, np.array([0.0, -1.0, 0.0])))
    u, v, z = cam.project(np.array([target, target + [0, -1.0, 0]]))
    assert np.allclose([u[0], v[0], z[0]], [20, 15, 5])
    assert math.isclose(u[1], 20, abs_tol=1e-9) and v[1] < 15  # world up is image up
    # Looking straight along up still gives a rotation.
    w2c = look_at(eye, eye + [0, -1.0, 0], np.array([0.0, -1.0, 0.0]))
    assert np.allclose(w2c[:3, :3] @ w2c[:3, :3].T, np.eye(3))
