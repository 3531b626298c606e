"""The procedural benchmark: exact ray casting, textures, cameras, splits, simulated backbone."""

import json
import math

import numpy as np
import pytest

from phgs_cli.io.camera import Camera, load_camera
from phgs_cli.io.ply import read_gaussians
from phgs_cli.synth import SPLITS, generate_scene, split_of, split_seeds
from phgs_cli.synth.backbone import matrix_to_quat, simulate_sharp, surfel_frames
from phgs_cli.synth.cameras import sample_frames, source_camera, target_cameras
from phgs_cli.synth.primitives import Box, Cylinder, Sphere, rotation_y
from phgs_cli.synth.raycast import camera_rays, cast, render_view
from phgs_cli.synth.scene import Lighting, Scene, random_scene
from phgs_cli.synth.textures import KINDS, Texture, random_texture

W, H = 33, 21  # odd width and height: the centre pixel's ray is the optical axis
CAM = Camera(W, H, 30.0, 30.0, W / 2, H / 2)


def _scene(*objects) -> Scene:
    room = Box(
        center=np.array([0.0, 0.0, 1.0]),
        rotation=np.eye(3),
        textures=(0,),
        half=np.array([50.0, 50.0, 2.0]),
        inside=True,
    )  # back wall at z = 3
    light = Lighting(0.5, np.array([0.0, -1.0, 0.0]), 0.5, np.array([0.0, 1.0, 0.0]), 0.2)
    tex = [Texture("plaster", (0.5, 0.5, 0.5), (0.7, 0.6, 0.5), 0.3)]
    return Scene([room, *objects], tex, light)


def _depth(scene, cam=CAM):
    return render_view(scene, cam, supersample=1, with_depth=True)[1]


def test_plane_depth_is_exact():
    # The back wall z = 3 seen by a camera at the origin looking down +z: depth 3 everywhere.
    depth = _depth(_scene())
    np.testing.assert_allclose(depth, 3.0, atol=1e-12)


def test_tilted_plane_depth():
    # A room rotated 30 degrees about y: the back wall is the plane n.p = 3 with
    # n = (sin 30, 0, cos 30). Along a ray (x, y, 1) t, depth t = 3 / (n.(x, y, 1)).
    rot = rotation_y(math.radians(30))
    room = Box(
        center=rot @ np.array([0, 0, 1.0]),
        rotation=rot,
        textures=(0,),
        half=np.array([50.0, 50.0, 2.0]),
        inside=True,
    )
    scene = _scene()
    scene.primitives[0] = room
    depth = _depth(scene)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    x, y = (jj - CAM.cx) / CAM.fx, (ii - CAM.cy) / CAM.fy
    n = rot @ np.array([0, 0, 1.0])
    np.testing.assert_allclose(depth, 3.0 / (n[0] * x + n[1] * y + n[2]), rtol=1e-12)


def test_sphere_depth_matches_quadratic():
    c, r = np.array([0.1, -0.05, 2.0]), 0.5
    depth = _depth(_scene(Sphere(center=c, rotation=np.eye(3), textures=(0,), radius=r)))
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.stack([(jj - CAM.cx) / CAM.fx, (ii - CAM.cy) / CAM.fy, np.ones_like(jj)], -1)
    a = (d * d).sum(-1)
    b = -2 * (d @ c)
    cc = c @ c - r * r
    disc = b * b - 4 * a * cc
    expected = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 3.0)
    assert (disc >= 0).sum() > 20  # the sphere covers a good part of the image
    np.testing.assert_allclose(depth, expected, rtol=1e-10)


def test_rotated_box_and_cylinder_on_axis():
    # A cube turned 45 degrees shows its edge: nearest point at z = 3 - 0.5 * sqrt(2).
    box = Box(
        center=np.array([0, 0, 2.5]),
        rotation=rotation_y(math.pi / 4),
        textures=(0,),
        half=np.array([0.5, 0.5, 0.5]),
    )
    assert _depth(_scene(box))[H // 2, W // 2] == pytest.approx(2.5 - 0.5 * math.sqrt(2), abs=1e-12)
    cyl = Cylinder(
        center=np.array([0, 0, 2.0]), rotation=np.eye(3), textures=(0,), radius=0.4, half_height=0.3
    )
    assert _depth(_scene(cyl))[H // 2, W // 2] == pytest.approx(1.6, abs=1e-12)
    # Seen from above (camera pitched to look down the cylinder's axis), the cap is hit.
    down = np.eye(4)
    down[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # camera z = world +y (down)
    down[:3, 3] = -down[:3, :3] @ np.array([0, -1.0, 2.0])  # centre 1 m above the cylinder
    cam = Camera(W, H, 30.0, 30.0, W / 2, H / 2, down)
    assert _depth(_scene(cyl), cam)[H // 2, W // 2] == pytest.approx(0.7, abs=1e-12)


def test_second_hit_is_the_surface_behind():
    sphere = Sphere(center=np.array([0, 0, 2.0]), rotation=np.eye(3), textures=(0,), radius=0.5)
    scene = _scene(sphere)
    o, d = camera_rays(CAM, np.array([W / 2]), np.array([H / 2]))
    first = cast(scene, o, d)
    assert first.prim[0] == 1 and first.t[0] == pytest.approx(1.5)
    second = cast(scene, o, d, after=first.t, exclude=first.prim)
    assert second.prim[0] == 0 and second.t[0] == pytest.approx(3.0)
    # Normals face the ray: the sphere's front normal points back at the camera.
    np.testing.assert_allclose(first.normal[0], [0, 0, -1], atol=1e-12)


def test_numba_kernel_matches_numpy_reference():
    scene = random_scene(np.random.default_rng(5))
    cam = Camera(64, 48, 55.0, 55.0, 32, 24)
    jj, ii = np.meshgrid(np.arange(64) + 0.5, np.arange(48) + 0.5)
    o, d = camera_rays(cam, jj.ravel(), ii.ravel())
    fast, ref = cast(scene, o, d), cast(scene, o, d, reference=True)
    np.testing.assert_array_equal(fast.prim, ref.prim)
    np.testing.assert_allclose(fast.t, ref.t, rtol=1e-9)
    np.testing.assert_allclose(fast.normal, ref.normal, atol=1e-9)
    np.testing.assert_allclose(fast.albedo, ref.albedo, atol=1e-9)
    f2 = cast(scene, o, d, after=fast.t, exclude=fast.prim)
    r2 = cast(scene, o, d, after=ref.t, exclude=ref.prim, reference=True)
    np.testing.assert_array_equal(f2.prim, r2.prim)
    np.testing.assert_allclose(np.where(f2.valid, f2.t, 0), np.where(r2.valid, r2.t, 0), rtol=1e-9)


def test_every_texture_kind_is_bounded_and_deterministic():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-3, 3, size=(2000, 2))
    for kind in KINDS:
        tex = random_texture(np.random.default_rng(1), "furniture", (kind,))
        a, b = tex.albedo(uv), tex.albedo(uv[::-1])[::-1]
        assert tex.kind == kind
        assert a.shape == (2000, 3) and (a >= 0).all() and (a <= 1).all()
        np.testing.assert_array_equal(a, b)  # order-independent
        assert a.std() > 0.005  # not flat


def test_checker_edges_are_exact():
    tex = Texture("checker", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.5, grain=0.0)
    uv = np.array([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [-0.25, 0.25]])
    np.testing.assert_allclose(tex.albedo(uv)[:, 0], [0, 1, 0, 1])


def test_targets_move_like_realestate_frames():
    rng = np.random.default_rng(3)
    for _ in range(5):
        scene = random_scene(rng)
        src = source_camera(rng, (256, 384))
        assert 0.84 * 384 <= src.fx <= 0.96 * 384
        cams, frames, _ = target_cameras(rng, src, scene.free_space, 4)
        assert len(set(frames)) == 4 and all(5 <= abs(f) <= 30 for f in frames)
        for cam in cams:
            c2w = np.linalg.inv(cam.world_to_camera)
            assert np.linalg.norm(c2w[:3, 3]) < 1.2  # metres
            angle = math.degrees(math.acos(np.clip((np.trace(c2w[:3, :3]) - 1) / 2, -1, 1)))
            assert angle < 10
            assert scene.free_space(c2w[None, :3, 3])[0]


def test_sample_frames_bounds():
    frames = sample_frames(np.random.default_rng(0), 10)
    assert len(set(frames)) == 10 and all(5 <= abs(f) <= 30 for f in frames)


def test_splits_are_disjoint():
    names = list(SPLITS)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not set(SPLITS[a]) & set(SPLITS[b])
    assert split_seeds("test", 3) == [20000, 20001, 20002]
    assert split_of(20005) == "test" and split_of(5) == "train" and split_of(15000) is None
    with pytest.raises(ValueError):
        split_seeds("nope", 1)


def test_surfel_frames_and_quaternions():
    n = np.array([[0, 0, -1.0], [0, -1.0, 0]])
    ray = np.array([[0.3, 0.1, 1.0], [0.0, 0.5, 1.0]])
    rot, cos = surfel_frames(n, ray)
    np.testing.assert_allclose(rot[:, :, 2], n)  # third axis is the normal
    np.testing.assert_allclose(
        np.einsum("nij,nik->njk", rot, rot), np.eye(3)[None].repeat(2, 0), atol=1e-12
    )
    d = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    np.testing.assert_allclose(cos, np.abs((n * d).sum(1)))
    q = matrix_to_quat(rot)
    # Back to a matrix: R = I + 2w[v]x + 2[v]x^2 for a unit quaternion (w, v).
    for qi, ri in zip(q, rot, strict=True):
        w, v = qi[0], qi[1:]
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        np.testing.assert_allclose(np.eye(3) + 2 * w * vx + 2 * vx @ vx, ri, atol=1e-12)


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    meta = generate_scene(out, 20000, "flash3d", (48, 64))
    return out, meta


def test_scene_folder_layout(small_scene):
    out, meta = small_scene
    for name in ("source.png", "camera.json", "dense.ply", "meta.json"):
        assert (out / name).exists()
    targets = sorted((out / "targets").glob("*.png"))
    assert len(targets) >= 4
    for t in targets:
        load_camera(t.with_suffix(".json"))
    assert json.loads((out / "meta.json").read_text())["seed"] == 20000
    assert np.array_equal(load_camera(out / "camera.json").world_to_camera, np.eye(4))


def test_flash3d_grid_layer_major_on_pixel_rays(small_scene):
    out, meta = small_scene
    gs = read_gaussians(out / "dense.ply")
    gh, gw = 48 + 64, 64 + 64
    assert len(gs) == 2 * gh * gw and gs.sh_degree == 1
    cam = load_camera(out / "camera.json")
    u, v, z = cam.project(gs.means.astype(np.float64))
    jj, ii = np.meshgrid(np.arange(gw) + 0.5 - 32, np.arange(gh) + 0.5 - 32)
    for layer in range(2):
        sl = slice(layer * gh * gw, (layer + 1) * gh * gw)
        np.testing.assert_allclose(u[sl], jj.ravel(), atol=1e-3)
        np.testing.assert_allclose(v[sl], ii.ravel(), atol=1e-3)
    n0 = gh * gw
    assert (z[n0:] >= z[:n0] * 0.999).mean() > 0.95  # layer 1 lies behind layer 0
    assert np.median(gs.opacities[:n0]) > 0.8  # layer 0 mostly opaque
    assert np.median(gs.opacities[n0:]) < np.median(gs.opacities[:n0])


def test_generation_is_deterministic(small_scene, tmp_path):
    out, _ = small_scene
    generate_scene(tmp_path, 20000, "flash3d", (48, 64))
    assert (tmp_path / "dense.ply").read_bytes() == (out / "dense.ply").read_bytes()
    assert (tmp_path / "targets" / "03.png").read_bytes() == (
        out / "targets" / "03.png"
    ).read_bytes()


def test_existing_scene_is_refused(small_scene):
    from phgs_cli.errors import OutputError

    with pytest.raises(OutputError):
        generate_scene(small_scene[0], 20000, "flash3d", (48, 64))


def test_generate_split_writes_the_manifest_and_keeps_existing_scenes(tmp_path):
    from phgs_cli.synth import generate_split

    seeds = [20000, 5000]  # a test seed and a train seed: named by their own split
    kw = {"size": (24, 32), "n_targets": 1, "fit_steps": 0}
    calls = []
    metas = generate_split(tmp_path, seeds, progress=lambda i, n, m: calls.append((i, n)), **kw)
    assert [m["name"] for m in metas] == ["test_20000", "train_05000"]
    assert calls == [(1, 2), (2, 2)]
    doc = json.loads((tmp_path / "manifest.json").read_text())
    assert doc["scenes"] == ["test_20000", "train_05000"] and doc["size"] == [24, 32]
    ply = tmp_path / "test_20000" / "dense.ply"
    before = ply.stat().st_mtime_ns
    again = generate_split(tmp_path, seeds[:1], skip_existing=True, info={"split": "x"}, **kw)
    assert ply.stat().st_mtime_ns == before  # kept, not regenerated
    assert again[0]["seed"] == 20000
    assert json.loads((tmp_path / "manifest.json").read_text())["split"] == "x"


def test_sharp_layout_round_trips(tmp_path):
    from phgs_cli.io.ply import write_gaussians

    rng = np.random.default_rng(0)
    scene = random_scene(rng)
    cam = source_camera(rng, (24, 32))
    img, _ = render_view(scene, cam, 1)
    gs = simulate_sharp(scene, cam, img, rng, grid=16)
    assert len(gs) == 2 * 16 * 16 and gs.sh_degree == 0
    write_gaussians(gs, tmp_path / "s.ply")
    back = read_gaussians(tmp_path / "s.ply")
    assert back.layout == "sharp"
    names = [e.name for e in back.header.elements]
    assert names == [
        "vertex",
        "extrinsic",
        "intrinsic",
        "image_size",
        "frame",
        "disparity",
        "color_space",
        "version",
    ]
    intr = back.header.element("intrinsic").data["intrinsic"]
    np.testing.assert_allclose(intr, [cam.fx, 0, 16, 0, cam.fx, 12, 0, 0, 1], rtol=1e-6)
    assert list(back.header.element("frame").data["frame"]) == [1, 512]


def test_brief_fit_sharpens_the_source_view_and_never_sees_targets(small_scene):
    from phgs_cli.synth.fit import source_weighted_schedule

    _, meta = small_scene
    fit = meta["fit"]
    assert fit["source_psnr_after"] > fit["source_psnr_before"] + 2.0
    assert not set(fit["extra_view_frames"]) & set(meta["target_frames"])
    sched = source_weighted_schedule(3, 9)
    assert sched.count(0) == 6 and set(sched) == {0, 1, 2}


def test_layer1_duplicates_walls_when_nothing_is_behind(small_scene):
    # Where a wall is the first hit, layer 1 is a slightly deeper copy with moderate opacity,
    # not a faint far one: pruning then leaves a surface behind instead of a hole.
    out, _ = small_scene
    gs = read_gaussians(out / "dense.ply")
    n0 = len(gs) // 2
    ratio = gs.means[n0:, 2] / gs.means[:n0, 2]
    near = (ratio > 1.0) & (ratio < 1.05)
    assert near.mean() > 0.3
    assert np.median(gs.opacities[n0:][near]) > 0.2


def test_every_seed_lays_out_a_scene():
    # Train seeds 121 and 146 drew a cabinet too large for the room's free floor and raised
    # "high - low < 0" in phgs synth; every seed of a split must give a scene.
    from phgs_cli.synth.generate import rng_streams

    seeds = [*range(0, 400), *SPLITS["val"][:100], *SPLITS["test"][:100]]
    for seed in seeds:
        scene = random_scene(rng_streams(seed)["scene"])
        assert len(scene.primitives) > 1, seed


@pytest.fixture(scope="module")
def two_view_scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("twoview")
    meta = generate_scene(out, 20000, "flash3d", (48, 64), views=2)
    return out, meta


def test_two_view_scene_keeps_the_source_grid_and_lists_its_views(small_scene, two_view_scene):
    out, meta = two_view_scene
    one = read_gaussians(small_scene[0] / "dense.ply")
    both = read_gaussians(out / "dense.ply")
    assert len(both) == 2 * len(one) == 2 * meta["views"]["gaussians_per_view"]
    # The source's grid comes first, exactly the single-view scene's.
    assert np.array_equal(both.means[: len(one)], one.means)
    assert np.array_equal(both.sh_dc[: len(one)], one.sh_dc)
    doc = json.loads((out / "views.json").read_text())
    assert doc["views"] == [
        {"image": "source.png", "camera": "camera.json"},
        {"image": "views/01.png", "camera": "views/01.json"},
    ]
    c2w = np.linalg.inv(load_camera(out / "views" / "01.json").world_to_camera)
    assert np.allclose(c2w[:3, :3], np.eye(3))
    step = meta["views"]["baseline_m"]
    assert abs(step) > 0.05 and np.allclose(c2w[:3, 3], [step, 0, 0], atol=1e-4)
    assert (out / "targets" / "00.png").read_bytes() == (
        small_scene[0] / "targets" / "00.png"
    ).read_bytes()


def test_second_view_grid_is_in_the_shared_world_frame(two_view_scene):
    import cv2

    from phgs_cli.evaluate.metrics import psnr
    from phgs_cli.raster import gaussian_tensors, rasterize

    out, meta = two_view_scene
    gs = read_gaussians(out / "dense.ply")
    n = meta["views"]["gaussians_per_view"]
    second = gs.subset(np.arange(n, 2 * n))
    cam2 = load_camera(out / "views" / "01.json")
    # Layer 0 of the second grid lies on the second camera's padded pixel rays, in world units.
    gh, gw = 48 + 64, 64 + 64
    u, v, _ = cam2.project(second.means[: gh * gw].astype(np.float64))
    jj, ii = np.meshgrid(np.arange(gw) + 0.5 - 32, np.arange(gh) + 0.5 - 32)
    np.testing.assert_allclose(u, jj.ravel(), atol=1e-3)
    np.testing.assert_allclose(v, ii.ravel(), atol=1e-3)
    img2 = cv2.cvtColor(cv2.imread(str(out / "views" / "01.png")), cv2.COLOR_BGR2RGB) / 255.0
    p = gaussian_tensors(second)

    def render(cam):
        return (
            rasterize(p["means"], p["quats"], p["log_scales"], p["opacity_logits"], p["sh"], cam)
            .image.clamp(0, 1)
            .numpy()
        )

    at_cam2 = psnr(render(cam2), img2)
    # Grids left in their own camera's frame would render the view at the source camera.
    at_source = psnr(render(load_camera(out / "camera.json")), img2)
    assert at_cam2 > 22.0 and at_cam2 > at_source + 5.0
