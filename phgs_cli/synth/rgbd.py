"""A Flash3D-like Gaussian grid from a real RGB-D frame (``benchmarks/make_rgbd_scenes.py``).

The synthetic benchmark simulates a backbone's depth error on ray-cast scenes; here the depth
is a sensor's (Kinect: noise, holes, colour-to-depth misregistration) and the views are real
photographs, so the refiner, trained on synthetic scenes only, can be checked on real images.
Everything else follows :mod:`phgs_cli.synth.backbone`: the padded grid, two layers per cell
(the second a plausible duplicate just behind the first, since nothing behind a surface is
measured), scales from the pixel footprint, surfel rotations from normals of the depth map,
SH degree 1 with a small view-dependent noise.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.synth.backbone import (
    SHARP_GRID,
    BackboneStyle,
    as_sharp_file,
    flash3d_grid,
    layer_noise,
    layer_params,
    matrix_to_quat,
    sharp_grid,
)
from phgs_cli.synth.raycast import camera_rays


def load_7scenes_frame(stem: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One 7-Scenes frame: ``STEM.color.jpg``/``.png``, ``STEM.depth.png``, ``STEM.pose.txt``.

    Returns:
        RGB [H, W, 3] in ``[0, 1]``, depth [H, W] in metres (0 where unmeasured: the files
        store millimetres with 0 or 65535 for none), camera-to-world [4, 4] (OpenCV axes).

    Raises:
        ValueError: a file is missing or unreadable.
    """
    stem = str(stem)
    bgr = cv2.imread(f"{stem}.color.jpg", cv2.IMREAD_COLOR)
    if bgr is None:
        bgr = cv2.imread(f"{stem}.color.png", cv2.IMREAD_COLOR)
    depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
    if bgr is None or depth is None or depth.dtype != np.uint16:
        raise ValueError(f"{stem}: no readable colour image or 16-bit depth PNG")
    try:
        c2w = np.loadtxt(f"{stem}.pose.txt").reshape(4, 4)
    except (OSError, ValueError):
        raise ValueError(f"{stem}.pose.txt: not a 4x4 matrix") from None
    depth_m = np.where(depth == 65535, 0, depth).astype(np.float64) / 1000.0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64) / 255.0, depth_m, c2w


def pose_from_quaternion(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """[4, 4] rigid transform from a translation [3] and a Hamilton quaternion [4], scalar last."""
    from phgs_cli.gaussians import quat_to_rotmat

    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = quat_to_rotmat(np.array([[w, x, y, z]]))[0]
    m[:3, 3] = t
    return m


def load_slambook_clip(folder: str | Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every frame of a clip in slambook2's ``ch5/rgbd`` layout, in the order of ``pose.txt``.

    ``color/N.png``, ``depth/N.pgm`` (16-bit millimetres, 0 = none) for N = 1, 2, ... and
    ``pose.txt``, one ``tx ty tz qx qy qz qw`` line per frame (camera-to-world, OpenCV axes).

    Returns:
        Per frame: RGB [H, W, 3] in ``[0, 1]``, depth [H, W] in metres, camera-to-world [4, 4].

    Raises:
        ValueError: a file is missing or unreadable, or ``pose.txt`` is not N x 7.
    """
    folder = Path(folder)
    try:
        poses = np.loadtxt(folder / "pose.txt", ndmin=2)
    except (OSError, ValueError):
        raise ValueError(f"{folder / 'pose.txt'}: missing or not numbers") from None
    if poses.shape[1] != 7:
        raise ValueError(f"{folder / 'pose.txt'}: {poses.shape[1]} columns, expected 7")
    frames = []
    for n, row in enumerate(poses, start=1):
        bgr = cv2.imread(str(folder / "color" / f"{n}.png"), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(folder / "depth" / f"{n}.pgm"), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth is None or depth.dtype != np.uint16:
            raise ValueError(
                f"{folder}: frame {n}: no readable color/{n}.png or 16-bit depth/{n}.pgm"
            )
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64) / 255.0
        frames.append(
            (rgb, depth.astype(np.float64) / 1000.0, pose_from_quaternion(row[:3], row[3:]))
        )
    return frames


def relative_world_to_camera(c2w_source: np.ndarray, c2w_target: np.ndarray) -> np.ndarray:
    """[4, 4] world-to-camera of a target view in the source camera's frame.

    The Gaussians of a single-view scene live in the source camera's frame, so the "world" of
    every target camera is that frame: ``inv(c2w_target) @ c2w_source``.
    """
    return np.linalg.inv(c2w_target) @ c2w_source


def fill_depth(depth: np.ndarray, radius: int = 5) -> np.ndarray:
    """[H, W] depth in metres with holes (0) filled by inpainting in log depth.

    Raises:
        ValueError: fewer than 1% of the pixels have a depth.
    """
    valid = depth > 0
    if valid.mean() < 0.01:
        raise ValueError(f"only {valid.mean():.1%} of the pixels have a depth")
    if valid.all():
        return depth.astype(np.float64)
    log_d = np.where(valid, np.log(np.where(valid, depth, 1.0)), 0.0).astype(np.float32)
    # Navier-Stokes: OpenCV's Telea method returns wrong values for float32 images.
    filled = cv2.inpaint(log_d, (~valid).astype(np.uint8), radius, cv2.INPAINT_NS)
    return np.where(valid, depth, np.exp(filled.astype(np.float64)))


def depth_normals(points: np.ndarray) -> np.ndarray:
    """[H, W, 3] camera-frame points -> [H, W, 3] unit normals facing the camera."""
    dy, dx = np.gradient(points, axis=(0, 1))
    n = np.cross(dx, dy)
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
    facing = np.einsum("hwc,hwc->hw", n, points) > 0
    return np.where(facing[..., None], -n, n)


def rgbd_gaussians(
    image: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    rng: np.random.Generator,
    pad: int = 32,
    style: BackboneStyle | None = None,
) -> GaussianSet:
    """Two layers of Gaussians on Flash3D's padded grid from a measured depth map.

    Args:
        image: [H, W, 3] source image in ``[0, 1]``.
        depth: [H, W] depth in metres along the optical axis, 0 where unmeasured.
        camera: the source camera at ``W x H`` (its frame is the output's frame).
        rng: generator (opacities, layer-1 offsets, rotation and SH noise).
        pad: border of the grid beyond the image, in pixels (Flash3D: 32).
        style: the backbone simulation's knobs (scale factors, opacities, noise; default
            :class:`BackboneStyle`).

    Returns:
        ``2 (H + 2 pad) (W + 2 pad)`` Gaussians, layer-major ``(k, h, w)``, SH degree 1.
    """
    style = style or BackboneStyle()
    _check_sizes(image, depth, camera)
    h, w = depth.shape
    us, vs, grid = flash3d_grid(camera, pad)
    gh, gw = grid
    # Beyond the image there is no measurement: a backbone extrapolates, here the border's
    # depth is carried outward and its colour blurred, with the simulation's lower opacity.
    log_z = np.log(fill_depth(depth)).astype(np.float32)
    log_z = cv2.copyMakeBorder(log_z, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    # A sensor's depth is quantised: neighbours tie, and the fit then leans on an exact
    # front-to-back order that a 0.1% move breaks (the source view's PSNR drops by several dB
    # on a 7-Scenes frame). A CNN's depth is soft across edges and noisy per Gaussian; so is
    # this one, with the simulated backbone's settings.
    if style.depth_edge_blur > 0:
        log_z = cv2.GaussianBlur(
            log_z, (0, 0), style.depth_edge_blur, borderType=cv2.BORDER_REPLICATE
        )
    z0 = np.exp(log_z.astype(np.float64)).ravel()
    z0 = z0 * np.exp(rng.normal(0, style.depth_jitter, len(z0)))
    img = image.astype(np.float32)
    colour0 = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    if pad:
        blurred = cv2.GaussianBlur(colour0, (0, 0), 3.0)
        colour0[:pad], colour0[-pad:] = blurred[:pad], blurred[-pad:]
        colour0[:, :pad], colour0[:, -pad:] = blurred[:, :pad], blurred[:, -pad:]
    colour0 = colour0.reshape(-1, 3).astype(np.float64)
    inside = (us >= 0) & (us < w) & (vs >= 0) & (vs < h)

    _, dirs = camera_rays(camera, us, vs)
    smooth = cv2.GaussianBlur(log_z, (0, 0), 1.0).astype(np.float64)
    normal = depth_normals((dirs * np.exp(smooth).reshape(-1, 1)).reshape(gh, gw, 3))
    normal = normal.reshape(-1, 3)

    return _two_layers(z0, colour0, inside, normal, dirs, camera.fx, rng, style, sh_degree=1)


def rgbd_sharp_gaussians(
    image: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    rng: np.random.Generator,
    style: BackboneStyle | None = None,
    grid: int = SHARP_GRID,
) -> GaussianSet:
    """Two layers of Gaussians on SHARP's ``grid x grid`` cells from a measured depth map.

    The cells are smaller than a pixel (768 x 768 over 384 x 256: 0.41 px), each Gaussian a
    footprint of its cell, SH degree 0: the layout of a backbone rendered without dilation.

    Args:
        image: [H, W, 3] source image in ``[0, 1]``.
        depth: [H, W] depth in metres along the optical axis, 0 where unmeasured.
        camera: the source camera at ``W x H`` (its frame is the output's frame).
        rng: generator (opacities, layer-1 offsets, rotations).
        style: the backbone simulation's knobs (default :class:`BackboneStyle`).
        grid: cells per side.

    Returns:
        ``2 grid^2`` Gaussians, layer-major ``(k, row, column)``, SH degree 0, SHARP layout
        with a header for ``camera``.
    """
    style = style or BackboneStyle()
    _check_sizes(image, depth, camera)
    us, vs, shape = sharp_grid(camera, grid)
    cell = float(np.sqrt(camera.width * camera.height) / grid)
    # Sensor depth is sampled, not interpolated, so a depth edge stays one (nearest pixel).
    log_depth = np.log(fill_depth(depth)).astype(np.float32)
    log_z = _at_cells(log_depth, us, vs, shape, cv2.INTER_NEAREST)
    if style.depth_edge_blur > 0:
        log_z = cv2.GaussianBlur(
            log_z, (0, 0), style.depth_edge_blur / cell, borderType=cv2.BORDER_REPLICATE
        )
    z0 = np.exp(log_z.astype(np.float64)).ravel()
    z0 = z0 * np.exp(rng.normal(0, style.depth_jitter, len(z0)))
    colour0 = _at_cells(image.astype(np.float32), us, vs, shape, cv2.INTER_LINEAR)
    colour0 = colour0.reshape(-1, 3).astype(np.float64)
    _, dirs = camera_rays(camera, us, vs)
    smooth = cv2.GaussianBlur(log_z, (0, 0), 1.0 / cell).astype(np.float64)
    normal = depth_normals((dirs * np.exp(smooth).reshape(-1, 1)).reshape(*shape, 3))
    inside = np.ones(len(z0), bool)
    gs = _two_layers(
        z0, colour0, inside, normal.reshape(-1, 3), dirs, camera.fx / cell, rng, style, sh_degree=0
    )
    return as_sharp_file(gs, camera)


def _check_sizes(image: np.ndarray, depth: np.ndarray, camera: Camera) -> None:
    h, w = depth.shape
    if image.shape[:2] != (h, w) or (camera.height, camera.width) != (h, w):
        raise ValueError(
            f"image {image.shape[1]}x{image.shape[0]}, depth {w}x{h} and camera "
            f"{camera.width}x{camera.height} must have the same size"
        )


def _at_cells(img: np.ndarray, us, vs, shape: tuple[int, int], interp: int) -> np.ndarray:
    """``img`` sampled at the cell centres ``us, vs`` (pixel coordinates): ``shape`` + channels."""
    gh, gw = shape
    return cv2.remap(
        img,
        (us - 0.5).reshape(gh, gw).astype(np.float32),
        (vs - 0.5).reshape(gh, gw).astype(np.float32),
        interp,
        borderMode=cv2.BORDER_REPLICATE,
    )


def _two_layers(z0, colour0, inside, normal, dirs, fx, rng, style, sh_degree) -> GaussianSet:
    """The backbone's two layers over M cells: the measured surface and a plausible duplicate
    just behind it (nothing behind a surface is measured); ``fx`` in cells."""
    m = len(z0)
    opacity0 = np.where(inside, rng.normal(*style.opacity0, m), rng.normal(*style.opacity0_pad, m))
    z1 = z0 * rng.uniform(*style.empty_offset, m)
    colour1 = colour0 + rng.normal(0, 0.03, colour0.shape)
    opacity1 = rng.normal(*style.opacity1_empty, m)
    sh0, sh1 = style.sh_noise if sh_degree else (0.0, 0.0)
    noise0 = layer_noise(rng, m, style, sh0)
    noise1 = layer_noise(rng, m, style, sh1)
    l0 = layer_params(noise0, z0, dirs, normal, colour0, opacity0, style.scale_factor0, style, fx)
    l1 = layer_params(noise1, z1, dirs, normal, colour1, opacity1, style.scale_factor1, style, fx)
    params = {k: np.concatenate([l0[k], l1[k]]).astype(np.float32) for k in l0}
    if not sh_degree:
        params["sh_rest"] = params["sh_rest"][:, :0]
    return GaussianSet(**params)


def move_gaussians(gs: GaussianSet, transform: np.ndarray) -> GaussianSet:
    """The set carried by a rigid motion: what it renders at a camera, the moved set renders
    at the moved camera (``world_to_camera @ inv(transform)``), view-dependent colour included.

    Used to put several frames' grids, each made in its own camera's frame, in one frame.

    Args:
        gs: the set, SH degree 0 or 1.
        transform: [4, 4] rotation and translation from the set's frame to the new one.

    Returns:
        The moved set (float32 parameters; scales, opacities and colours unchanged).

    Raises:
        ValueError: SH degree above 1 (its bands would need Wigner matrices, unused here).
    """
    if gs.sh_degree > 1:
        raise ValueError(f"move_gaussians handles SH degree 0 or 1, not {gs.sh_degree}")
    rot, shift = np.asarray(transform[:3, :3], float), np.asarray(transform[:3, 3], float)
    means = gs.means.astype(np.float64) @ rot.T + shift
    # Hamilton product q_rot * q: the Gaussian's axes turned by the motion.
    w1, v1 = (a := matrix_to_quat(rot[None])[0])[0], a[1:]
    q = gs.quats.astype(np.float64)
    w2, v2 = q[:, :1], q[:, 1:]
    quats = np.concatenate([w1 * w2 - v2 @ v1[:, None], w1 * v2 + w2 * v1 + np.cross(v1, v2)], 1)
    sh_rest = gs.sh_rest
    if gs.sh_degree == 1:
        # Band 1 is C1 * (-y, z, -x) . coefficients: per channel the vector (-c2, -c0, c1)
        # dotted with the view direction, which must turn with the directions.
        c = gs.sh_rest.astype(np.float64)
        v = np.stack([-c[:, 2], -c[:, 0], c[:, 1]], axis=1)  # [N, xyz, rgb]
        v = np.einsum("ij,njc->nic", rot, v)
        sh_rest = np.stack([-v[:, 1], v[:, 2], -v[:, 0]], axis=1)
    return replace(
        gs,
        means=means.astype(np.float32),
        quats=quats.astype(np.float32),
        sh_rest=np.asarray(sh_rest, dtype=np.float32),
    )
