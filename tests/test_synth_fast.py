"""The generator's fast paths (numba kernels, threads) agree bit for bit with their references."""

import numpy as np
import pytest

from phgs_cli.io.camera import Camera
from phgs_cli.synth import generate as G
from phgs_cli.synth import kernels, noise
from phgs_cli.synth.raycast import camera_rays, cast, shade, shade_numpy, texture_lut
from phgs_cli.synth.scene import random_scene
from phgs_cli.synth.textures import KINDS, random_texture


def _points(n=20000, seed=0, span=40.0):
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(-span, span, n), rng.uniform(-span, span, n)
    u[:50], v[:50] = np.round(u[:50]), np.round(v[:50])  # lattice points and integers
    u[50], v[50] = -0.0, 0.0
    return u, v


@pytest.mark.parametrize("seed", [0, 12345, 2**31 - 2, 2**32 + 7, -3])
def test_noise_kernels_match_numpy(seed):
    u, v = _points(seed=abs(seed) % 1000)
    fu, fv = np.floor(u), np.floor(v)
    expected = noise.hash2_numpy(fu, fv, seed)
    np.testing.assert_array_equal(noise.hash2(fu, fv, seed), expected)
    np.testing.assert_array_equal(
        noise.hash2(fu.astype(np.int64), fv.astype(np.int64), seed), expected
    )
    np.testing.assert_array_equal(
        noise.value_noise(u, v, seed), noise.value_noise_numpy(u, v, seed)
    )
    for octaves in (1, 3, 4):
        np.testing.assert_array_equal(
            noise.fbm(u, v, seed, octaves), noise.fbm_numpy(u, v, seed, octaves)
        )


@pytest.mark.parametrize("kind", KINDS)
def test_albedo_matches_numpy_reference(kind):
    rng = np.random.default_rng(3)
    for k, role in enumerate(("furniture", "wall", "inset", "floor")):
        tex = random_texture(np.random.default_rng(10 * k + len(kind)), role, (kind,))
        uv = rng.uniform(-12, 12, size=(5000, 2))
        uv[:20] = np.round(uv[:20] * 8) / 8
        np.testing.assert_array_equal(tex.albedo(uv), tex.albedo_numpy(uv))
        np.testing.assert_array_equal(tex.albedo(uv[::-1]), tex.albedo_numpy(uv[::-1]))


def _scene_rays(seed=5):
    scene = random_scene(np.random.default_rng(seed))
    cam = Camera(96, 64, 70.0, 70.0, 48, 32)
    jj, ii = np.meshgrid(np.arange(96) + 0.25, np.arange(64) + 0.75)
    o, d = camera_rays(cam, jj.ravel(), ii.ravel())
    return scene, o, d


@pytest.mark.parametrize("seed", [5, 20003])
def test_shade_matches_numpy_reference(seed):
    scene, o, d = _scene_rays(seed)
    first = cast(scene, o, d)
    second = cast(scene, o, d, after=first.t, exclude=first.prim)
    for hits in (first, second):
        np.testing.assert_array_equal(shade(scene, hits, o, d), shade_numpy(scene, hits, o, d))
        acc = np.full((len(d), 3), 0.25)
        np.testing.assert_array_equal(
            shade(scene, hits, o, d, out=acc), 0.25 + shade_numpy(scene, hits, o, d)
        )


def test_group_by_texture_is_a_stable_argsort():
    scene, o, d = _scene_rays()
    hits = cast(scene, o, d)
    packed = kernels.pack(scene.primitives)
    o3 = np.ascontiguousarray(np.broadcast_to(o, d.shape))
    normal, face, uv = kernels.surface_info(*packed, o3, np.ascontiguousarray(d), hits.t, hits.prim)
    lut_off, lut, nface = texture_lut(scene)
    order, bounds, uv_sorted = kernels.group_by_texture(
        hits.prim, face, uv, lut_off, lut, nface, len(scene.textures)
    )
    tex = np.full(len(d), -1)
    hit = hits.prim >= 0
    tex[hit] = lut[lut_off[hits.prim[hit]] + np.minimum(face[hit], nface[hits.prim[hit]] - 1)]
    ref = np.argsort(tex, kind="stable")
    np.testing.assert_array_equal(order, ref)
    np.testing.assert_array_equal(
        bounds, np.searchsorted(tex[ref], np.arange(len(scene.textures) + 1))
    )
    np.testing.assert_array_equal(uv_sorted, uv[ref])


def test_threaded_generation_matches_serial(tmp_path, monkeypatch):
    # Views and backbone layers run concurrently; the files must equal a one-thread run's.
    kwargs = {"size": (40, 56), "fit_steps": 0}
    G.generate_scene(tmp_path / "threads", 20003, "flash3d", **kwargs)
    monkeypatch.setattr(G, "_workers", lambda: 1)
    G.generate_scene(tmp_path / "serial", 20003, "flash3d", **kwargs)
    serial = sorted(p for p in (tmp_path / "serial").rglob("*") if p.is_file())
    files = [p.relative_to(tmp_path / "serial") for p in serial if p.name != "meta.json"]
    assert len(files) == 1 + 1 + 1 + 2 * 4  # dense.ply, source.png, camera.json, targets
    for f in files:
        assert (tmp_path / "serial" / f).read_bytes() == (tmp_path / "threads" / f).read_bytes()
