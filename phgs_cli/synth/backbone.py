"""Simulated single-view backbones: K Gaussians per grid cell, as Flash3D and SHARP emit them.

What a trained backbone's output looks like, and what this simulation reproduces:

- Layer 0 sits on the visible surface, along the pixel's ray, at a depth with a realistic
  relative error (a global scale error, a low-frequency field of several per cent, softened
  across depth edges the way a CNN's depth map is, and a little per-pixel noise), coloured from
  the source pixel, mostly opaque.
- Layer 1 sits on the surface hidden behind (the scene ray-cast past the first hit) with a
  degraded, low-frequency colour and opacities spread over the whole range; where nothing is
  behind (the first hit is a wall), it is a plausible duplicate of the surface slightly behind
  it (0.5-4 % deeper, same colour, moderate opacity), as a trained backbone's second layer is.
- Scales come from the pixel footprint at the Gaussian's depth (sigma 1.6-2x the footprint:
  a trained backbone's Gaussians overlap several pixels, which is why pruning half of them
  degrades gracefully), stretched on surfaces seen at a grazing angle and thin along the
  normal; rotations follow the surface normal with noise. The brief fit
  (:mod:`phgs_cli.synth.fit`) then sharpens colours and opacities against that overlap.
- SH degree 1 coefficients carry a small view-dependent noise.

The output is in the world frame (the source camera's, which sits at its origin), layer-major
``(k, h, w)`` order.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from phgs_cli.gaussians import SH_C0, GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.io.ply.sharp import sharp_header
from phgs_cli.synth.noise import fbm
from phgs_cli.synth.raycast import camera_rays, cast, shade

SHARP_GRID = 768


@dataclass(frozen=True)
class BackboneStyle:
    """Knobs of the simulation (defaults tuned against the realism checks)."""

    depth_scale_sigma: float = 0.1  # global relative depth error
    depth_field_amp: float = 0.35  # low-frequency relative error amplitude
    depth_field_cells: float = 60.0  # feature size of that field, in grid cells
    depth_jitter: float = 0.015  # per-Gaussian relative depth noise (a CNN's depth is noisy)
    depth_edge_blur: float = 0.8  # grid cells; softens depth across object boundaries
    scale_factor0: float = 1.6  # layer-0 sigma / pixel footprint (trained backbones overlap)
    scale_factor1: float = 2.0  # layer-1 sigma / pixel footprint
    normal_thickness: float = 0.15  # sigma along the normal / tangential sigma
    rotation_noise: float = 0.08  # radians
    opacity0: tuple = (4.0, 1.0)  # logit mean, std, layer 0 inside the image
    opacity0_pad: tuple = (2.0, 1.2)  # layer 0 in the padded border
    opacity1: tuple = (-0.3, 1.6)  # layer 1 with a hidden surface behind
    opacity1_empty: tuple = (-0.5, 1.2)  # layer 1 duplicating the surface where nothing is behind
    empty_offset: tuple = (1.005, 1.04)  # its depth / layer 0's depth
    colour1_blur: float = 4.0  # grid cells
    colour1_mix: float = 0.6  # share of the hidden surface's colour in layer 1's
    sh_noise: tuple = (0.02, 0.04)  # std of degree-1 SH coefficients per layer


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """[N, 3, 3] rotation matrices to [N, 4] unit quaternions, w first."""
    m = r
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    q = np.zeros((len(m), 4))
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    best = np.argmax(cand, axis=1)
    for case in range(4):
        s = best == case
        if not s.any():
            continue
        mm = m[s]
        if case == 0:
            t = np.sqrt(np.maximum(1.0 + tr[s], 1e-12)) * 2
            q[s] = np.stack(
                [
                    0.25 * t,
                    (mm[:, 2, 1] - mm[:, 1, 2]) / t,
                    (mm[:, 0, 2] - mm[:, 2, 0]) / t,
                    (mm[:, 1, 0] - mm[:, 0, 1]) / t,
                ],
                1,
            )
        elif case == 1:
            t = np.sqrt(np.maximum(1.0 + mm[:, 0, 0] - mm[:, 1, 1] - mm[:, 2, 2], 1e-12)) * 2
            q[s] = np.stack(
                [
                    (mm[:, 2, 1] - mm[:, 1, 2]) / t,
                    0.25 * t,
                    (mm[:, 0, 1] + mm[:, 1, 0]) / t,
                    (mm[:, 0, 2] + mm[:, 2, 0]) / t,
                ],
                1,
            )
        elif case == 2:
            t = np.sqrt(np.maximum(1.0 + mm[:, 1, 1] - mm[:, 0, 0] - mm[:, 2, 2], 1e-12)) * 2
            q[s] = np.stack(
                [
                    (mm[:, 0, 2] - mm[:, 2, 0]) / t,
                    (mm[:, 0, 1] + mm[:, 1, 0]) / t,
                    0.25 * t,
                    (mm[:, 1, 2] + mm[:, 2, 1]) / t,
                ],
                1,
            )
        else:
            t = np.sqrt(np.maximum(1.0 + mm[:, 2, 2] - mm[:, 0, 0] - mm[:, 1, 1], 1e-12)) * 2
            q[s] = np.stack(
                [
                    (mm[:, 1, 0] - mm[:, 0, 1]) / t,
                    (mm[:, 0, 2] + mm[:, 2, 0]) / t,
                    (mm[:, 1, 2] + mm[:, 2, 1]) / t,
                    0.25 * t,
                ],
                1,
            )
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _axis_angle_matrices(v: np.ndarray) -> np.ndarray:
    """[N, 3] axis-angle vectors to [N, 3, 3] rotations (Rodrigues)."""
    theta = np.linalg.norm(v, axis=1)
    k = v / np.maximum(theta, 1e-12)[:, None]
    kx = np.zeros((len(v), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * kx + (1 - c) * kx @ kx


def surfel_frames(normal: np.ndarray, ray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface-aligned frames for Gaussians on surfaces.

    Args:
        normal: [N, 3] unit normals facing the camera (zeros allowed: then the frame faces the
            ray).
        ray: [N, 3] viewing directions (any length).

    Returns:
        rotation [N, 3, 3] with columns (in-plane axis along the ray's projection, second
        in-plane axis, normal), and ``|cos|`` [N] of the angle between ray and normal.
    """
    d = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    n = np.where((np.abs(normal).sum(1) > 0)[:, None], normal, -d)
    cos = np.abs(np.einsum("ij,ij->i", n, d))
    t1 = d - np.einsum("ij,ij->i", d, n)[:, None] * n
    norm = np.linalg.norm(t1, axis=1)
    # Head-on rays have no in-plane projection: any tangent will do.
    alt = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t1 = np.where((norm > 1e-6)[:, None], t1 / np.maximum(norm, 1e-12)[:, None], alt)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([t1, t2, n], axis=2), cos


def _smooth_field(shape: tuple[int, int], cells: float, seed: int) -> np.ndarray:
    """[h, w] smooth noise in about ``[-1, 1]`` with features ``cells`` grid cells across."""
    h, w = shape
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return (fbm(jj.ravel() / cells, ii.ravel() / cells, seed, octaves=3).reshape(h, w) - 0.5) * 2


def layer_noise(rng, m, style, sh_std):
    """The random draws of one layer, in the order :func:`layer_params` uses them."""
    rot = rng.normal(0, style.rotation_noise, (m, 3))
    foot = rng.normal(0, 0.08, m)
    return rot, foot, rng.normal(0, sh_std, (m, 3, 3))


def layer_params(noise, z, dirs, normal, colour, opacity, scale_factor, style, fx, origin=None):
    """Gaussian parameters for one layer of M cells, given its :func:`layer_noise`.

    ``origin`` is the camera centre the rays leave from (none: the world origin, where a
    scene's source camera sits).
    """
    rot_noise, foot_noise, sh_rest = noise
    means = dirs * z[:, None]
    if origin is not None:
        # A context view away from the source: its Gaussians still go in the world frame.
        means = means + origin
    frames, cos = surfel_frames(normal, dirs)
    frames = _axis_angle_matrices(rot_noise) @ frames
    foot = z / fx * scale_factor * np.exp(foot_noise)
    # Grazing surfaces spread a pixel's footprint along the in-plane axis facing the ray.
    s1 = foot / np.maximum(cos, 0.3)
    scales = np.stack([s1, foot, foot * style.normal_thickness], axis=1)
    return {
        "means": means,
        "quats": matrix_to_quat(frames),
        "log_scales": np.log(scales),
        "opacity_logits": opacity,
        "sh_dc": (np.clip(colour, 0, 1) - 0.5) / SH_C0,
        "sh_rest": sh_rest,
    }


def simulate_grid(
    scene,
    camera: Camera,
    image: np.ndarray,
    rng: np.random.Generator,
    us: np.ndarray,
    vs: np.ndarray,
    grid: tuple[int, int],
    cell_px: float,
    style: BackboneStyle = BackboneStyle(),
    sh_degree: int = 1,
) -> GaussianSet:
    """Two layers of Gaussians on a grid of rays through the source camera.

    Args:
        scene: the scene.
        camera: the view's camera (the source sits at the world origin; another context view
            anywhere in the world).
        image: [H, W, 3] the view's image in ``[0, 1]`` (what the backbone saw).
        rng: generator.
        us, vs: [gh * gw] image coordinates of the cell centres, row-major.
        grid: ``(gh, gw)``.
        cell_px: cell spacing in source pixels (1 for Flash3D, below 1 for SHARP).
        style: simulation knobs.
        sh_degree: 1 for Flash3D, 0 for SHARP.

    Returns:
        ``2 * gh * gw`` Gaussians, layer-major, INRIA layout (no header).
    """
    gh, gw = grid
    h, w = camera.height, camera.width
    o, dirs = camera_rays(camera, us, vs)
    # The source camera sits at the world origin: adding nothing keeps its output bit for bit.
    origin = None if not np.any(o) else o
    first = cast(scene, o, dirs)
    z_true = np.where(first.valid, first.t, 100.0)
    seed = int(rng.integers(0, 2**31 - 1))

    # Depth error: smooth in the image, softened across depth edges.
    log_err = rng.normal(0, style.depth_scale_sigma) + style.depth_field_amp * _smooth_field(
        grid, style.depth_field_cells / cell_px, seed
    )
    log_z = np.log(z_true).reshape(gh, gw)
    if style.depth_edge_blur > 0:
        sigma = style.depth_edge_blur / cell_px
        log_z = cv2.GaussianBlur(log_z, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    z0 = np.exp(log_z + log_err).ravel() * np.exp(rng.normal(0, style.depth_jitter, len(us)))

    # Colour of layer 0: the source pixel inside the image, a blurred guess outside it.
    inside = (us >= 0) & (us < w) & (vs >= 0) & (vs < h)
    src = (
        cv2.remap(
            image.astype(np.float32),
            (us - 0.5).reshape(gh, gw).astype(np.float32),
            (vs - 0.5).reshape(gh, gw).astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        .reshape(-1, 3)
        .astype(np.float64)
    )
    colour0 = src
    opacity0 = rng.normal(*style.opacity0, len(us))
    if not inside.all():
        true_rgb = shade(scene, first, o, dirs).reshape(gh, gw, 3)
        guess = cv2.GaussianBlur(true_rgb, (0, 0), 3.0).reshape(-1, 3)
        guess = guess * (1 + 0.15 * _smooth_field(grid, 40.0, seed + 1).reshape(-1, 1))
        colour0 = np.where(inside[:, None], src, guess)
        opacity0 = np.where(inside, opacity0, rng.normal(*style.opacity0_pad, len(us)))

    # Layer 1: the surface behind the first hit, ray-cast past it.
    second = cast(scene, o, dirs, after=first.t, exclude=first.prim)
    behind = second.valid
    hidden_rgb = shade(scene, second, o, dirs).reshape(gh, gw, 3)
    hidden_rgb = cv2.GaussianBlur(hidden_rgb, (0, 0), style.colour1_blur / cell_px).reshape(-1, 3)
    colour1 = np.where(
        behind[:, None],
        style.colour1_mix * hidden_rgb + (1 - style.colour1_mix) * colour0,
        colour0,
    )
    colour1 = colour1 + rng.normal(0, 0.03, colour1.shape)
    z1 = np.where(
        behind,
        np.where(behind, second.t, 1.0) * np.exp(log_err.ravel()),
        z0 * rng.uniform(*style.empty_offset, len(z0)),
    )
    # Layer 0's per-Gaussian jitter can carry it past a surface just behind it (a poster on a
    # wall); a backbone's second layer is behind its first, so keep the order.
    z1 = np.maximum(z1, z0 * 1.005)
    opacity1 = np.where(
        behind, rng.normal(*style.opacity1, len(z0)), rng.normal(*style.opacity1_empty, len(z0))
    )
    normal1 = np.where(behind[:, None], second.normal, first.normal)

    fx = camera.fx / cell_px
    sh0, sh1 = style.sh_noise if sh_degree else (0.0, 0.0)
    # Draw both layers' noise in order, then build the layers concurrently (numpy releases
    # the GIL): the same numbers as building them one after the other.
    noise0 = layer_noise(rng, len(z0), style, sh0)
    noise1 = layer_noise(rng, len(z1), style, sh1)
    with ThreadPoolExecutor(max_workers=1) as pool:
        job1 = pool.submit(
            layer_params,
            noise1,
            z1,
            dirs,
            normal1,
            colour1,
            opacity1,
            style.scale_factor1,
            style,
            fx,
            origin,
        )
        l0 = layer_params(
            noise0,
            z0,
            dirs,
            first.normal,
            colour0,
            opacity0,
            style.scale_factor0,
            style,
            fx,
            origin,
        )
        l1 = job1.result()
    params = {}
    for k in l0:
        a, b = l0[k], l1[k]
        # the float32 cast of the concatenation, without the float64 concatenation
        out = np.empty((len(a) + len(b), *a.shape[1:]), dtype=np.float32)
        out[: len(a)] = a
        out[len(a) :] = b
        params[k] = out
    if not sh_degree:
        params["sh_rest"] = params["sh_rest"][:, :0]
    return GaussianSet(**params)


def flash3d_grid(camera: Camera, pad: int = 32) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Cell centres of Flash3D's padded grid: ``(H + 2 pad) x (W + 2 pad)``, one per pixel."""
    gh, gw = camera.height + 2 * pad, camera.width + 2 * pad
    jj, ii = np.meshgrid(np.arange(gw, dtype=np.float64), np.arange(gh, dtype=np.float64))
    return (jj + 0.5 - pad).ravel(), (ii + 0.5 - pad).ravel(), (gh, gw)


def sharp_grid(
    camera: Camera, n: int = SHARP_GRID
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Cell centres of SHARP's ``n x n`` grid stretched over the image."""
    jj, ii = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64))
    return ((jj + 0.5) * camera.width / n).ravel(), ((ii + 0.5) * camera.height / n).ravel(), (n, n)


def simulate_flash3d(
    scene,
    camera: Camera,
    image: np.ndarray,
    rng: np.random.Generator,
    pad: int = 32,
    style: BackboneStyle = BackboneStyle(),
) -> GaussianSet:
    """Flash3D-like output: padded grid, K=2, SH degree 1, ``2 (H+2p)(W+2p)`` Gaussians."""
    us, vs, grid = flash3d_grid(camera, pad)
    return simulate_grid(scene, camera, image, rng, us, vs, grid, 1.0, style, sh_degree=1)


def simulate_sharp(
    scene,
    camera: Camera,
    image: np.ndarray,
    rng: np.random.Generator,
    style: BackboneStyle = BackboneStyle(),
    grid: int = SHARP_GRID,
) -> GaussianSet:
    """SHARP-like output: ``grid x grid x 2`` Gaussians over the image, SHARP file layout."""
    us, vs, shape = sharp_grid(camera, grid)
    cell = float(np.sqrt(camera.width * camera.height) / grid)
    gs = simulate_grid(scene, camera, image, rng, us, vs, shape, cell, style, sh_degree=0)
    return as_sharp_file(gs, camera)


def as_sharp_file(gs: GaussianSet, camera: Camera) -> GaussianSet:
    """``gs`` (means in ``camera``'s frame) in SHARP's file layout: a header with the source
    camera and the 10th / 90th percentile disparity SHARP writes. Sets both in place."""
    disp = 1.0 / np.maximum(gs.means[:, 2].astype(np.float64), 1e-6)
    q = np.quantile(disp, [0.1, 0.9])
    gs.header = sharp_header(
        len(gs), camera.width, camera.height, camera.fx, disparity=(float(q[0]), float(q[1]))
    )
    gs.layout = "sharp"
    return gs
