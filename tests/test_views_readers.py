"""Camera files of trained scenes (phgs_cli.views): INRIA cameras.json and COLMAP's text model.

Hand-worked poses check each convention (which way the rotation goes, where the centre is);
real RGB-D clips with measured poses check them against geometry: a point seen in one frame's
depth must land, in another frame read through our reader, where that frame measured it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phgs_cli.errors import CameraError, UsageError
from phgs_cli.views import load_cameras, load_colmap_text, load_inria_cameras

# A camera at the origin looking along world +x with image down = world +y: its axes in world
# are x = (0, 0, -1), y = (0, 1, 0), z = (1, 0, 0), the columns of its camera-to-world rotation.
LOOK_X = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]


def inria_entry(i=0, **over):
    e = {"id": i, "img_name": f"{i:05d}", "width": 40, "height": 30, "fx": 50.0, "fy": 50.0,
         "position": [0.0, 0.0, 0.0], "rotation": np.eye(3).tolist()}  # fmt: skip
    e.update(over)
    return e


def write_json(path: Path, data) -> Path:
    path.write_text(json.dumps(data))
    return path


# ---- INRIA cameras.json ----------------------------------------------------------------------


def test_inria_position_is_the_centre_and_rotation_maps_camera_axes_to_world(tmp_path):
    f = write_json(
        tmp_path / "cameras.json", [inria_entry(position=[1.0, 2.0, 3.0], rotation=LOOK_X)]
    )
    (view,) = load_inria_cameras(f)
    cam = view.camera
    assert (cam.width, cam.height, cam.cx, cam.cy) == (40, 30, 20.0, 15.0)
    assert np.allclose(view.centre, [1, 2, 3])
    assert np.allclose(view.direction, [1, 0, 0])
    # 5 ahead of the camera: the principal point; then 1 along world -z, the camera's +x: right.
    u, v, z = cam.project(np.array([[6.0, 2.0, 3.0], [6.0, 2.0, 2.0], [6.0, 3.0, 3.0]]))
    assert np.allclose(z, 5)
    assert np.allclose(u, [20, 20 + 50 / 5, 20]) and np.allclose(v, [15, 15, 15 + 50 / 5])


def test_inria_names_and_origins(tmp_path):
    entries = [inria_entry(0), inria_entry(1, img_name="DSC_0042"), inria_entry(2)]
    del entries[2]["img_name"]
    views = load_inria_cameras(write_json(tmp_path / "cameras.json", entries))
    assert [v.name for v in views] == ["00000", "DSC_0042", "2"]
    assert views[1].origin == "cameras.json #1 'DSC_0042'"
    assert views.source == "inria" and all(v.image is None for v in views)


def test_inria_rotation_with_rounding_is_made_exact(tmp_path):
    rot = np.round(np.array(LOOK_X) + 1e-5, 4)
    (view,) = load_inria_cameras(
        write_json(tmp_path / "c.json", [inria_entry(rotation=rot.tolist())])
    )
    r = view.camera.world_to_camera[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.allclose(view.direction, [1, 0, 0], atol=1e-4)


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"width": 40}, r"entry 1: missing 'height', 'position', 'rotation', 'fx', 'fy'"),
        (inria_entry(fx="50"), r"entry 1: 'fx' must be a number"),
        (inria_entry(fx=-1.0), r"entry 1: 'fx' must be positive"),
        (inria_entry(width=40.5), r"entry 1: 'width' must be a positive integer"),
        (inria_entry(position=[0, 0]), r"entry 1: 'position' must be a list of 3 numbers"),
        (inria_entry(rotation=(2 * np.eye(3)).tolist()), r"entry 1: 'rotation' is not a rotation"),
        (
            inria_entry(rotation=np.diag([1.0, 1, -1]).tolist()),
            r"entry 1: 'rotation' is a reflection",
        ),
        (
            inria_entry(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, None]]),
            r"entry 1: 'rotation' must be",
        ),
        ([1, 2], r"entry 1: expected a JSON object"),
    ],
)
def test_inria_bad_entry_names_file_entry_and_field(tmp_path, entry, message):
    f = write_json(tmp_path / "cameras.json", [inria_entry(0), entry])
    with pytest.raises(CameraError, match=message) as err:
        load_inria_cameras(f)
    assert err.value.path == str(f)


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"a": 1}', "expected a JSON list of camera entries"),
        ("[]", "lists no cameras"),
        ("[{", "not valid JSON"),
        ("[" * 100000 + "]" * 100000, "not valid JSON"),
    ],
)
def test_inria_bad_file(tmp_path, text, message):
    f = tmp_path / "cameras.json"
    f.write_text(text)
    with pytest.raises(CameraError, match=message):
        load_inria_cameras(f)


def test_inria_missing_file(tmp_path):
    with pytest.raises(CameraError, match="no such cameras file"):
        load_inria_cameras(tmp_path / "nope.json")


# ---- COLMAP text -----------------------------------------------------------------------------


def write_colmap(folder: Path, cameras: str, images: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(cameras)
    (folder / "images.txt").write_text(images)
    return folder


HEADER = "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT\n"
IMG_HEADER = "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, ..., NAME\n"


def test_colmap_quaternion_and_translation_are_world_to_camera(tmp_path):
    # q = (cos 45, 0, sin 45, 0): 90 degrees about y, so a world point (-5, 0, 0) is at
    # (0, 0, 5) in the camera before the translation; t = (0, 0, 1) puts it 6 ahead.
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    folder = write_colmap(
        tmp_path / "m",
        HEADER + "1 PINHOLE 40 30 50 60 19.5 14.5\n",
        IMG_HEADER + f"7 {c} 0 {s} 0 0 0 1 1 frame_7.jpg\n\n",
    )
    (view,) = load_colmap_text(folder)
    cam = view.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (50, 60, 19.5, 14.5)
    u, v, z = cam.project(np.array([[-5.0, 0, 0]]))
    assert np.allclose([u[0], v[0], z[0]], [19.5, 14.5, 6])
    # The centre is -R^T t: R^T (0, 0, 1) is world (-1, 0, 0), so the camera sits at (1, 0, 0).
    assert np.allclose(view.centre, [1, 0, 0])
    assert view.name == "frame_7.jpg" and view.origin == "images.txt image 7 'frame_7.jpg'"


def test_colmap_models_and_distortion_note(tmp_path):
    folder = write_colmap(
        tmp_path / "m",
        HEADER
        + "1 SIMPLE_PINHOLE 40 30 50 20 15\n"
        + "2 SIMPLE_RADIAL 40 30 55 20 15 0.01\n"
        + "3 OPENCV 40 30 50 51 20 15 0 0 0 0\n"
        + "4 RADIAL 40 30 52 20 15 0.1 -0.02\n",
        IMG_HEADER
        + "1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0 -1\n"
        + "2 1 0 0 0 0 0 0 2 b.png\n\n"
        + "3 1 0 0 0 0 0 0 3 c.png\n\n"
        + "4 1 0 0 0 0 0 0 4 d.png\n",
    )
    views = load_colmap_text(folder / "images.txt")
    assert [(v.camera.fx, v.camera.fy) for v in views] == [(50, 50), (55, 55), (50, 51), (52, 52)]
    # OPENCV with zero distortion is a pinhole; the two with distortion are noted.
    (note,) = views.notes
    assert note.startswith("2 of 4 views have lens distortion (RADIAL, SIMPLE_RADIAL)")


def test_colmap_image_lines_without_points_lines(tmp_path):
    folder = write_colmap(
        tmp_path / "m",
        "1 PINHOLE 40 30 50 50 20 15\n",
        "1 1 0 0 0 0 0 0 1 a.png\n2 1 0 0 0 1 0 0 1 b.png\n3 1 0 0 0 2 0 0 1 c.png\n",
    )
    views = load_colmap_text(folder)
    assert [v.name for v in views] == ["a.png", "b.png", "c.png"]
    assert np.allclose([v.centre[0] for v in views], [0, -1, -2])


def test_colmap_finds_sparse_0_and_dispatch(tmp_path):
    write_colmap(
        tmp_path / "scene" / "sparse" / "0",
        "1 PINHOLE 4 3 5 5 2 1.5\n",
        "1 1 0 0 0 0 0 0 1 a.png\n\n",
    )
    assert load_cameras(tmp_path / "scene").source == "colmap"
    assert load_cameras(tmp_path / "scene" / "sparse" / "0" / "cameras.txt").source == "colmap"
    (tmp_path / "out").mkdir()
    write_json(tmp_path / "out" / "cameras.json", [inria_entry()])
    assert load_cameras(tmp_path / "out").source == "inria"
    assert load_cameras(tmp_path / "out" / "cameras.json").source == "inria"


@pytest.mark.parametrize(
    "cameras, images, message",
    [
        (
            "1 OPENCV_FISHEYE 40 30 50 50 20 15 0 0 0 0\n",
            "",
            r"line 1: camera model OPENCV_FISHEYE is a fisheye",
        ),
        ("1 PINHOLE 40 30 50 50 20\n", "", r"line 1: PINHOLE takes 4 parameters, got 3"),
        ("1 PINHOLE 40 30 50 nan 20 15\n", "", r"line 1: PARAMS must be finite"),
        ("1 PINHOLE 0 30 50 50 20 15\n", "", r"WIDTH and HEIGHT must be positive"),
        ("# only comments\n", "", "lists no cameras"),
        ("1 PINHOLE 40 30 50 50 20 15\n", "# none\n", "lists no images"),
        (
            "1 PINHOLE 40 30 50 50 20 15\n",
            "\n\n1 1 0 0 0 0 0 0 2 a.png\n\n",
            r"line 3: image 1 uses camera 2",
        ),
        (
            "1 PINHOLE 40 30 50 50 20 15\n",
            "1 0 0 0 0 0 0 0 1 a.png\n\n",
            r"line 1: quaternion .* norm 0",
        ),
        (
            "1 PINHOLE 40 30 50 50 20 15\n",
            "1 1 0 0 0 0 0 1 a.png\n\n",
            r"line 1: expected IMAGE_ID",
        ),
        (
            "1 PINHOLE 40 30 50 50 20 15\n",
            "1 1 0 0 x 0 0 0 1 a.png\n\n",
            r"line 1: QW QX .* must be numbers",
        ),
    ],
)
def test_colmap_bad_files(tmp_path, cameras, images, message):
    folder = write_colmap(tmp_path / "m", cameras, images)
    with pytest.raises(CameraError, match=message):
        load_colmap_text(folder)


def test_colmap_binary_only_is_refused_with_the_conversion(tmp_path):
    (tmp_path / "cameras.bin").write_bytes(b"\0" * 8)
    (tmp_path / "images.bin").write_bytes(b"\0" * 8)
    with pytest.raises(CameraError, match="model_converter"):
        load_cameras(tmp_path)


def test_load_cameras_refuses_other_files(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(CameraError, match="not a cameras file"):
        load_cameras(tmp_path / "x.txt")
    with pytest.raises(UsageError, match="--cameras: no such file or folder"):
        load_cameras(tmp_path / "none")
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "cameras.txt").write_text("1 PINHOLE 4 3 5 5 2 1.5\n")
    with pytest.raises(CameraError, match="needs images.txt beside it"):
        load_cameras(tmp_path / "m")


# ---- real poses: 7-Scenes ------------------------------------------------------------------


def _seven_scenes(shared_data: Path, frames: list[int]):
    import cv2

    root = shared_data / "7scenes_redkitchen"
    if not root.is_dir():
        pytest.skip("7scenes_redkitchen is not in shared/data")
    out = []
    for f in frames:
        stem = root / "frames" / f"frame-{f:06d}"
        c2w = np.loadtxt(f"{stem}.pose.txt").reshape(4, 4)
        depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED).astype(np.float64)
        depth[depth == 65535] = 0
        out.append((f"frame-{f:06d}.color", c2w, depth / 1000.0))
    return root, out


def _reprojection_residual(cam_a, depth_a, cam_b, depth_b) -> float:
    """Median |depth| disagreement of frame a's depth points seen in frame b, in metres."""
    h, w = depth_a.shape
    ii, jj = np.mgrid[0:h:4, 0:w:4]
    d = depth_a[ii, jj]
    ok = d > 0
    # Back-project with camera a's pose written out by hand (pixel centres at +0.5).
    x = (jj[ok] + 0.5 - cam_a.cx) / cam_a.fx * d[ok]
    y = (ii[ok] + 0.5 - cam_a.cy) / cam_a.fy * d[ok]
    pc = np.stack([x, y, d[ok]], axis=1)
    w2c = cam_a.world_to_camera
    world = (pc - w2c[:3, 3]) @ w2c[:3, :3]
    u, v, z = cam_b.project(world)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    db = depth_b[v[inside].astype(int), u[inside].astype(int)]
    seen = db > 0
    assert seen.sum() > 1000
    return float(np.median(np.abs(db[seen] - z[inside][seen])))


def test_seven_scenes_poses_through_cameras_json_agree_with_depth(shared_data, tmp_path):
    root, frames = _seven_scenes(shared_data, [0, 100, 200])
    entries = [
        {"id": i, "img_name": name, "width": 640, "height": 480, "position": c2w[:3, 3].tolist(),
         "rotation": c2w[:3, :3].tolist(), "fx": 585.0, "fy": 585.0}
        for i, (name, c2w, _) in enumerate(frames)
    ]  # fmt: skip
    views = load_cameras(write_json(tmp_path / "cameras.json", entries))
    for k in (1, 2):
        # SOURCE.md measured 8-18 mm read as camera-to-world, 280-580 mm read the other way.
        assert (
            _reprojection_residual(views[0].camera, frames[0][2], views[k].camera, frames[k][2])
            < 0.05
        )


def test_seven_scenes_poses_through_colmap_agree_with_depth(shared_data, tmp_path):
    from scipy.spatial.transform import Rotation

    root, frames = _seven_scenes(shared_data, [0, 150, 290])
    lines = []
    for i, (name, c2w, _) in enumerate(frames, start=1):
        w2c = np.linalg.inv(c2w)
        qx, qy, qz, qw = Rotation.from_matrix(w2c[:3, :3]).as_quat()
        t = w2c[:3, 3]
        nums = " ".join(f"{x:.17g}" for x in (qw, qx, qy, qz, *t))
        lines.append(f"{i} {nums} 1 {name}.jpg\n\n")
    folder = write_colmap(tmp_path / "m", "1 PINHOLE 640 480 585 585 320 240\n", "".join(lines))
    views = load_cameras(folder)
    for k in (1, 2):
        assert (
            _reprojection_residual(views[0].camera, frames[0][2], views[k].camera, frames[k][2])
            < 0.05
        )
    # And the photos are found by COLMAP's names (with extension) in the frames folder.
    from phgs_cli.views import attach_images

    with_photos = attach_images(views, root / "frames")
    assert [v.image.name for v in with_photos] == [f"{n}.jpg" for n, _, _ in frames]
