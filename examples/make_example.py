"""Make the bundled example scene ``examples/room/``.

A small textured room with two spheres, ray-cast exactly, and a simulated pixel-aligned
backbone output (K=2 Gaussians per pixel, layer-major, SH degree 1, source camera frame):
layer 0 on the first surface hit with a little depth noise, layer 1 on the surface behind it
(or pushed back and faint where there is none). Two target views with cameras are ray-cast
from nearby poses. Run ``python examples/make_example.py`` to regenerate it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from phgs_cli.camera import Camera, save_camera
from phgs_cli.gaussians import SH_C0, GaussianSet
from phgs_cli.image import save_image
from phgs_cli.ply import write_gaussians

H, W = 96, 128
CAM = Camera(W, H, 110.0, 110.0, W / 2, H / 2)
# Planes as (normal, offset): points p with n.p = d, normals facing the camera.
PLANES = [
    (np.array([0.0, 0.0, -1.0]), -5.0),  # back wall z = 5
    (np.array([0.0, -1.0, 0.0]), -1.2),  # floor y = 1.2
    (np.array([0.0, 1.0, 0.0]), -1.2),  # ceiling y = -1.2
    (np.array([1.0, 0.0, 0.0]), -2.0),  # left wall x = -2
    (np.array([-1.0, 0.0, 0.0]), -2.0),  # right wall x = 2
]
SPHERES = [(np.array([0.4, 0.45, 3.0]), 0.55), (np.array([-0.8, -0.2, 3.8]), 0.45)]
LIGHT = np.array([0.4, -0.8, -0.45]) / np.linalg.norm([0.4, -0.8, -0.45])


def rays(cam: Camera):
    """Per-pixel ray origins and unit directions [H*W, 3] in world coordinates."""
    j, i = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = np.stack([(j - cam.cx) / cam.fx, (i - cam.cy) / cam.fy, np.ones_like(j)], -1).reshape(-1, 3)
    c2w = np.linalg.inv(cam.world_to_camera)
    d = d @ c2w[:3, :3].T
    return np.broadcast_to(c2w[:3, 3], d.shape), d / np.linalg.norm(d, axis=1, keepdims=True)


def intersect(o, d, skip_spheres=False):
    """Nearest hit: distance [N], normal [N, 3], surface id [N] (0..4 planes, 5+ spheres)."""
    n = len(d)
    best = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    sid = np.full(n, -1)
    for k, (nrm, off) in enumerate(PLANES):
        den = d @ nrm
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (off - o @ nrm) / den
        hit = (den < 0) & (t > 1e-6) & (t < best)
        best[hit], normal[hit], sid[hit] = t[hit], nrm, k
    if not skip_spheres:
        for k, (c, r) in enumerate(SPHERES):
            oc = o - c
            b = np.einsum("ij,ij->i", oc, d)
            disc = b * b - (np.einsum("ij,ij->i", oc, oc) - r * r)
            t = -b - np.sqrt(np.maximum(disc, 0))
            hit = (disc > 0) & (t > 1e-6) & (t < best)
            best[hit], sid[hit] = t[hit], 5 + k
            p = o[hit] + t[hit, None] * d[hit]
            normal[hit] = (p - c) / r
    return best, normal, sid


def albedo(p, sid):
    """Procedural textures: checkers, stripes and a smooth gradient per surface."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    base = np.array(
        [
            [0.8, 0.75, 0.65],
            [0.55, 0.4, 0.3],
            [0.9, 0.9, 0.9],
            [0.5, 0.6, 0.7],
            [0.7, 0.55, 0.6],
            [0.85, 0.3, 0.2],
            [0.2, 0.5, 0.8],
        ]
    )[sid]
    checker = ((np.floor(x * 2) + np.floor(y * 2) + np.floor(z * 2)) % 2)[:, None]
    stripes = (0.5 + 0.5 * np.sin(9 * x + 3 * z))[:, None]
    tex = np.where((sid == 0)[:, None], 0.6 + 0.4 * checker, 1.0)
    tex = np.where((sid == 1)[:, None], 0.7 + 0.3 * stripes, tex)
    tex = np.where((sid >= 5)[:, None], 0.75 + 0.25 * checker, tex)
    return base * tex


def shade(o, d, t, normal, sid):
    p = o + t[:, None] * d
    lam = np.clip(normal @ LIGHT, 0, 1)[:, None] * 0.6 + 0.4
    return np.clip(albedo(p, sid) * lam, 0, 1), p


def render(cam: Camera) -> np.ndarray:
    o, d = rays(cam)
    t, normal, sid = intersect(o, d)
    rgb, _ = shade(o, d, t, normal, sid)
    return rgb.reshape(cam.height, cam.width, 3).astype(np.float32)


def simulate_backbone(seed: int = 0) -> tuple[GaussianSet, np.ndarray]:
    rng = np.random.default_rng(seed)
    o, d = rays(CAM)
    t0, n0, s0 = intersect(o, d)
    rgb0, p0 = shade(o, d, t0, n0, s0)
    t1, n1, s1 = intersect(o, d, skip_spheres=True)
    behind = s0 >= 5  # a sphere occludes a wall: layer 1 sits on that wall
    rgb1, p1 = shade(o, d, t1, n1, s1)
    # Flat-walled pixels have nothing behind them: push layer 1 back and make it faint.
    p1 = np.where(behind[:, None], p1, o + (t0 * 1.15)[:, None] * d)
    rgb1 = np.where(behind[:, None], 0.8 * rgb1 + 0.1, rgb0)
    z0, z1 = p0[:, 2], p1[:, 2]
    # Depth noise scales along the ray, so the centre stays on its pixel's ray.
    p0 = p0 * (1 + 0.01 * rng.standard_normal(len(p0)))[:, None]
    means = np.concatenate([p0, p1]).astype(np.float32)
    depth = np.concatenate([z0, z1])
    n = len(means)
    log_s = np.log(np.repeat((depth / CAM.fx * 0.75)[:, None], 3, 1)).astype(np.float32)
    op = np.concatenate(
        [
            rng.normal(3.0, 1.0, len(p0)),
            np.where(behind, rng.normal(1.0, 1.0, len(p1)), rng.normal(-3.0, 1.5, len(p1))),
        ]
    )
    rgb = np.concatenate([rgb0, rgb1])
    gs = GaussianSet(
        means=means,
        quats=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        log_scales=log_s,
        opacity_logits=op.astype(np.float32),
        sh_dc=((rgb - 0.5) / SH_C0).astype(np.float32),
        sh_rest=np.zeros((n, 3, 3), np.float32),
    )
    return gs, rgb0.reshape(H, W, 3).astype(np.float32)


def target_camera(dx, dy, dz, yaw_deg) -> Camera:
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = rot, [dx, dy, dz]
    return Camera(W, H, CAM.fx, CAM.fy, CAM.cx, CAM.cy, np.linalg.inv(c2w))


def main(out: Path) -> None:
    (out / "targets").mkdir(parents=True, exist_ok=True)
    gs, src = simulate_backbone()
    save_image(out / "source.png", src)
    save_camera(CAM, out / "camera.json")
    write_gaussians(gs, out / "dense.ply")
    for k, (dx, dy, dz, yaw) in enumerate([(0.25, 0.0, 0.1, -3.0), (-0.2, -0.05, 0.2, 2.5)]):
        cam = target_camera(dx, dy, dz, yaw)
        save_image(out / "targets" / f"{k:02d}.png", render(cam))
        save_camera(cam, out / "targets" / f"{k:02d}.json")
    print(f"wrote {out} ({len(gs)} Gaussians)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "room")
