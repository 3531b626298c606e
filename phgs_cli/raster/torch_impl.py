"""Slow pure-PyTorch twin of the fast rasterizer; autograd provides its backward.

It follows gsplat 1.5.3's ``_torch_impl.py`` semantics (EWA projection with Jacobian clipping,
per-axis 3.33-sigma radii, 16x16 tiles, front-to-back compositing with the alpha and
transmittance thresholds). Each tile is evaluated densely against the Gaussians whose radius
rectangle touches it, so memory is ``[256 x Gaussians in the tile]`` per tile: fine for tests and
small scenes, far too slow for real ones. Any dtype works (float64 for ``gradcheck``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from phgs_cli.gaussians import rotmat_entries
from phgs_cli.raster import consts
from phgs_cli.raster.consts import DEFAULT_EPS2D


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """[N, 4] w-first quaternions (any norm) to [N, 3, 3] rotation matrices."""
    r = torch.stack(rotmat_entries(*F.normalize(quats, dim=-1).unbind(-1)), dim=-1)
    return r.reshape(-1, 3, 3)


def sh_basis(degree: int, dirs: torch.Tensor) -> torch.Tensor:
    """[N, 3] unit directions to [N, (degree+1)^2] real SH basis values (gsplat's order)."""
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, consts.SH_C0)]
    if degree >= 1:
        out += [-consts.SH_C1 * y, consts.SH_C1 * z, -consts.SH_C1 * x]
    if degree >= 2:
        out += [
            consts.SH_C2_XY * x * y,
            -consts.SH_C2_XY * y * z,
            consts.SH_C2_ZZ * z * z - consts.SH_C2_K,
            -consts.SH_C2_XY * x * z,
            consts.SH_C2_XX * (x * x - y * y),
        ]
    if degree >= 3:
        zz = -consts.SH_C3_C1 * z * z + consts.SH_C3_C0
        out += [
            -consts.SH_C3_A * y * (3 * x * x - y * y),
            2 * consts.SH_C3_B * x * y * z,
            zz * y,
            z * (consts.SH_C3_D1 * z * z - consts.SH_C3_D0),
            zz * x,
            consts.SH_C3_B * z * (x * x - y * y),
            -consts.SH_C3_A * x * (x * x - 3 * y * y),
        ]
    return torch.stack(out, dim=-1)


def project(means, quats, log_scales, opacity_logits, camera, eps2d, near, far):
    """EWA projection of world-frame Gaussians, gsplat 1.5.3 conventions.

    Returns:
        dict with ``means2d`` [N, 2], ``conics`` [N, 3] (upper triangle of the inverse 2D
        covariance), ``depths`` [N], ``opacities`` [N], ``radii`` [N, 2] int32 (0 = culled),
        ``valid`` [N] bool, ``cov2d`` [N, 2, 2] (with ``eps2d`` added).
    """
    dt, dev = means.dtype, means.device
    w2c = torch.as_tensor(camera.world_to_camera, dtype=dt, device=dev)
    rot, trans = w2c[:3, :3], w2c[:3, 3]
    means_c = means @ rot.T + trans
    x, y, z = means_c.unbind(-1)
    in_depth = (z > near) & (z < far)
    # Culled Gaussians still go through the arithmetic; a safe z keeps NaNs out of autograd.
    z = torch.where(in_depth, z, torch.ones_like(z))
    rmat = quat_to_rotmat(quats)
    m = rmat * torch.exp(log_scales)[:, None, :]
    cov_c = rot @ (m @ m.transpose(1, 2)) @ rot.T

    fx, fy, cx, cy, w, h = camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height
    tan_x, tan_y = 0.5 * w / fx, 0.5 * h / fy
    extra = consts.CLIP - 1.0
    tx = z * torch.clamp(x / z, min=-(cx / fx + extra * tan_x), max=(w - cx) / fx + extra * tan_x)
    ty = z * torch.clamp(y / z, min=-(cy / fy + extra * tan_y), max=(h - cy) / fy + extra * tan_y)
    zero = torch.zeros_like(z)
    jac = torch.stack(
        [fx / z, zero, -fx * tx / (z * z), zero, fy / z, -fy * ty / (z * z)], dim=-1
    ).reshape(-1, 2, 3)
    cov2d = jac @ cov_c @ jac.transpose(1, 2)
    cov2d = cov2d + eps2d * torch.eye(2, dtype=dt, device=dev)
    a, b, c = cov2d[:, 0, 0], 0.5 * (cov2d[:, 0, 1] + cov2d[:, 1, 0]), cov2d[:, 1, 1]
    det = a * c - b * b
    ok = in_depth & (det > 0)
    det_safe = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], dim=-1)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    opac = torch.sigmoid(opacity_logits)

    with torch.no_grad():
        rx = torch.ceil(consts.EXTEND * torch.sqrt(a.clamp_min(0)))
        ry = torch.ceil(consts.EXTEND * torch.sqrt(c.clamp_min(0)))
        mx, my = means2d[:, 0], means2d[:, 1]
        inside = (mx + rx > 0) & (mx - rx < w) & (my + ry > 0) & (my - ry < h)
        valid = ok & (opac >= consts.ALPHA_MIN) & inside
        radii = torch.stack([rx, ry], dim=-1).where(valid[:, None], torch.zeros_like(mx)[:, None])
    return {
        "means2d": means2d,
        "conics": conics,
        "depths": means_c[:, 2],
        "opacities": opac,
        "radii": radii.to(torch.int32),
        "valid": valid,
        "cov2d": cov2d,
    }


def colors_from_sh(means, sh, degree, camera):
    """[N, 3] colours ``max(SH(dir) + 0.5, 0)``, dir from the camera centre to each mean."""
    w2c = torch.as_tensor(camera.world_to_camera, dtype=means.dtype, device=means.device)
    campos = -w2c[:3, :3].T @ w2c[:3, 3]
    dirs = F.normalize(means - campos, dim=-1)
    nb = (degree + 1) ** 2
    rgb = (sh_basis(degree, dirs)[:, :, None] * sh[:, :nb]).sum(dim=1)
    return torch.clamp_min(rgb + 0.5, 0.0)


def rasterize_torch(
    means,
    quats,
    log_scales,
    opacity_logits,
    sh,
    camera,
    *,
    sh_degree=None,
    background=None,
    eps2d=DEFAULT_EPS2D,
    near=0.01,
    far=1e10,
):
    """Reference twin of :func:`phgs_cli.raster.rasterize` (same arguments and outputs).

    Returns:
        ``(image [H, W, 3], alpha [H, W], depth [H, W], radii [N, 2], weight_sum [N])``.
    """
    dt, dev = means.dtype, means.device
    n = means.shape[0]
    h, w = camera.height, camera.width
    degree = sh_degree if sh_degree is not None else int(math.isqrt(sh.shape[1])) - 1
    p = project(means, quats, log_scales, opacity_logits, camera, eps2d, near, far)
    colors = colors_from_sh(means, sh, degree, camera)
    feats = torch.cat([colors, p["depths"][:, None]], dim=-1)  # colour + depth channels

    valid_idx = torch.nonzero(p["valid"]).flatten()
    # Front to back; a stable sort breaks depth ties by index, as the fast path does.
    order = valid_idx[torch.sort(p["depths"][valid_idx].detach(), stable=True).indices]
    m2d, con, op, ft = p["means2d"][order], p["conics"][order], p["opacities"][order], feats[order]
    radii = p["radii"][order].to(dt)
    with torch.no_grad():
        t_min = torch.floor((m2d.detach() - radii) / consts.TILE)
        t_max = torch.ceil((m2d.detach() + radii) / consts.TILE)

    acc = torch.zeros(h, w, 4, dtype=dt, device=dev)
    trans = torch.ones(h, w, dtype=dt, device=dev)
    wsum = torch.zeros(len(order), dtype=dt, device=dev)
    tiles_x, tiles_y = -(-w // consts.TILE), -(-h // consts.TILE)
    acc_rows, trans_rows = [], []
    for ty in range(tiles_y):
        acc_row, trans_row = [], []
        for tx in range(tiles_x):
            x0, y0 = tx * consts.TILE, ty * consts.TILE
            x1, y1 = min(x0 + consts.TILE, w), min(y0 + consts.TILE, h)
            sel = (t_min[:, 0] <= tx) & (t_max[:, 0] > tx)
            sel &= (t_min[:, 1] <= ty) & (t_max[:, 1] > ty)
            ids = torch.nonzero(sel).flatten()
            if len(ids) == 0:
                acc_row.append(acc[y0:y1, x0:x1])
                trans_row.append(trans[y0:y1, x0:x1])
                continue
            ys, xs = torch.meshgrid(
                torch.arange(y0, y1, dtype=dt, device=dev) + 0.5,
                torch.arange(x0, x1, dtype=dt, device=dev) + 0.5,
                indexing="ij",
            )
            dx = xs.reshape(-1, 1) - m2d[ids, 0]  # [pixels, G]
            dy = ys.reshape(-1, 1) - m2d[ids, 1]
            cc = con[ids]
            sigma = 0.5 * (cc[:, 0] * dx * dx + cc[:, 2] * dy * dy) + cc[:, 1] * dx * dy
            alpha = torch.clamp_max(op[ids] * torch.exp(-sigma), consts.ALPHA_MAX)
            ok = (sigma >= 0) & (alpha >= consts.ALPHA_MIN)
            a_ok = torch.where(ok, alpha, torch.zeros_like(alpha))
            # next_T of every candidate; once it falls to T_MIN the pixel stops for good, and
            # the cumulative product only falls further, so the mask stays off afterwards.
            next_t = torch.cumprod(1 - a_ok, dim=1)
            use = ok & (next_t.detach() > consts.T_MIN)
            a_use = torch.where(use, alpha, torch.zeros_like(alpha))
            t_after = torch.cumprod(1 - a_use, dim=1)
            t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], dim=1)
            wgt = a_use * t_before
            acc_row.append((wgt @ ft[ids]).reshape(y1 - y0, x1 - x0, 4))
            trans_row.append(t_after[:, -1].reshape(y1 - y0, x1 - x0))
            wsum = wsum.index_add(0, ids, wgt.sum(0))
        acc_rows.append(torch.cat(acc_row, dim=1))
        trans_rows.append(torch.cat(trans_row, dim=1))
    acc = torch.cat(acc_rows, dim=0)
    trans = torch.cat(trans_rows, dim=0)

    alpha_img = 1 - trans
    bg = torch.zeros(3, dtype=dt, device=dev) if background is None else background.to(dt)
    image = acc[..., :3] + trans[..., None] * bg
    depth = acc[..., 3] / alpha_img.clamp_min(consts.DEPTH_ALPHA_EPS)
    weight_sum = torch.zeros(n, dtype=dt, device=dev).index_add(0, order, wsum).detach()
    return image, alpha_img, depth, p["radii"], weight_sum
