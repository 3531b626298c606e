"""Exact ray casting of a procedural scene: first hits, hits past a given depth, and shading.

All work is vectorised over rays with numpy; a ray batch is split into chunks so memory stays
bounded for the SHARP grid (1.2 M rays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.io.camera import Camera
from phgs_cli.synth import kernels

CHUNK = 1 << 17


@dataclass
class Hits:
    """Where a batch of M rays ``o + t d`` hit the scene.

    Attributes:
        t: [M] ray parameter of the hit (``inf`` for none). With camera rays whose ``d`` has
            unit camera-z component, ``t`` is the camera depth.
        prim: [M] index of the primitive hit, -1 for none.
        normal: [M, 3] unit world normal facing the ray (zeros for none).
        albedo: [M, 3] texture colour (zeros for none).
    """

    t: np.ndarray
    prim: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.prim >= 0


def _nearest_numpy(scene, o, d, after, exclude) -> tuple[np.ndarray, np.ndarray]:
    """Reference twin of :func:`phgs_cli.synth.kernels.nearest_hit`: every primitive, every ray."""
    m = len(o)
    ts = np.stack([p.entry_t(o, d) for p in scene.primitives])  # [P, M]
    if after is not None:
        ts[ts <= after[None, :] * (1 + 1e-7) + 1e-7] = np.inf
    if exclude is not None:
        sel = exclude >= 0
        ts[exclude[sel], np.nonzero(sel)[0]] = np.inf
    prim = np.argmin(ts, axis=0)
    t = ts[prim, np.arange(m)]
    return t, np.where(np.isfinite(t), prim, -1)


def _nearest_numba(scene, o, d, after, exclude) -> tuple[np.ndarray, np.ndarray]:
    packed = _packed(scene)
    m = len(o)
    after = np.full(m, -np.inf) if after is None else np.ascontiguousarray(after, dtype=np.float64)
    exclude = (
        np.full(m, -1, np.int64) if exclude is None else np.ascontiguousarray(exclude, np.int64)
    )
    return kernels.nearest_hit(
        *packed, np.ascontiguousarray(o), np.ascontiguousarray(d), after, exclude
    )


def prepare(scene) -> None:
    """Pack the scene for the kernels now (before threads share it)."""
    _packed(scene)
    texture_lut(scene)


def texture_lut(scene):
    lut = scene.__dict__.get("_texture_lut")
    if lut is None:
        lut_off = np.cumsum([0] + [len(p.textures) for p in scene.primitives])
        flat = np.concatenate([np.asarray(p.textures) for p in scene.primitives])
        lut = scene.__dict__["_texture_lut"] = (lut_off, flat, np.diff(lut_off))
    return lut


def _packed(scene):
    packed = scene.__dict__.get("_packed")
    if packed is None:
        packed = scene.__dict__["_packed"] = kernels.pack(scene.primitives)
    return packed


def _surface_numpy(scene, o, d, t, prim):
    """Reference twin of :func:`phgs_cli.synth.kernels.surface_info`."""
    m = len(o)
    normal, face, uv = np.zeros((m, 3)), np.zeros(m, np.int64), np.zeros((m, 2))
    for i, p in enumerate(scene.primitives):
        idx = np.nonzero(prim == i)[0]
        if len(idx) == 0:
            continue
        n, face[idx], uv[idx] = p.surface(o[idx] + t[idx, None] * d[idx])
        # Face the ray, so shading and backbone rotations see the visible side.
        flip = np.einsum("ij,ij->i", n, d[idx]) > 0
        n[flip] *= -1
        normal[idx] = n
    return normal, face, uv


def _cast_chunk(scene, o, d, after, exclude, reference: bool = False) -> Hits:
    m = len(o)
    if reference:
        t, prim = _nearest_numpy(scene, o, d, after, exclude)
        normal, face, uv = _surface_numpy(scene, o, d, t, prim)
    else:
        t, prim = _nearest_numba(scene, o, d, after, exclude)
        normal, face, uv = kernels.surface_info(*_packed(scene), o, d, t, prim)
    albedo = np.zeros((m, 3))
    # One texture per (primitive, face): gather the rays of each and evaluate once.
    lut_off, lut, nface = texture_lut(scene)
    if reference:
        tex_id = np.full(m, -1, np.int64)
        hit = prim >= 0
        tex_id[hit] = lut[lut_off[prim[hit]] + np.minimum(face[hit], nface[prim[hit]] - 1)]
        order = np.argsort(tex_id, kind="stable")
        bounds = np.searchsorted(tex_id[order], np.arange(len(scene.textures) + 1))
        for k in range(len(scene.textures)):
            sel = order[bounds[k] : bounds[k + 1]]
            if len(sel):
                albedo[sel] = scene.textures[k].albedo(uv[sel])
        return Hits(t, prim, normal, albedo)
    order, bounds, uv_sorted = kernels.group_by_texture(
        prim, face, uv, lut_off, lut, nface, len(scene.textures)
    )
    for k in range(len(scene.textures)):
        lo, hi = bounds[k], bounds[k + 1]
        if hi > lo:
            kernels.scatter_rows(albedo, order, scene.textures[k].albedo(uv_sorted[lo:hi]), lo)
    return Hits(t, prim, normal, albedo)


def cast(
    scene,
    o: np.ndarray,
    d: np.ndarray,
    after: np.ndarray | None = None,
    exclude: np.ndarray | None = None,
    reference: bool = False,
) -> Hits:
    """Intersect rays with the scene.

    Args:
        scene: a :class:`phgs_cli.synth.scene.Scene`.
        o: [M, 3] or [3] ray origins.
        d: [M, 3] ray directions (any length).
        after: [M] only hits with ``t > after`` count (the surface behind a first hit).
        exclude: [M] primitive index to ignore per ray (-1: none), e.g. the first-hit object.
        reference: use the slow numpy intersection instead of the numba kernel.
    """
    d = np.asarray(d, dtype=np.float64)
    o = np.broadcast_to(np.asarray(o, dtype=np.float64), d.shape)
    parts = []
    for s in range(0, len(d), CHUNK):
        sl = slice(s, s + CHUNK)
        parts.append(
            _cast_chunk(
                scene,
                # A copy: a broadcast chunk is read-only, and the kernels would be compiled a
                # second time for read-only arrays.
                np.array(o[sl], order="C"),
                d[sl],
                None if after is None else after[sl],
                None if exclude is None else exclude[sl],
                reference,
            )
        )
    if len(parts) == 1:
        return parts[0]
    return Hits(
        *(np.concatenate([getattr(h, f) for h in parts]) for f in ("t", "prim", "normal", "albedo"))
    )


def shade_numpy(scene, hits: Hits, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Reference twin of :func:`shade`."""
    o = np.broadcast_to(np.asarray(o, dtype=np.float64), d.shape)
    pts = o + np.where(hits.valid, hits.t, 0.0)[:, None] * d
    light = scene.lighting
    to_l = light.point - pts
    dist2 = np.einsum("ij,ij->i", to_l, to_l)
    to_l = to_l / np.sqrt(np.maximum(dist2, 1e-12))[:, None]
    lam_p = np.clip(np.einsum("ij,ij->i", hits.normal, to_l), 0, None)
    lam_d = np.clip(hits.normal @ (-light.direction), 0, None)
    falloff = light.point_power / (1.0 + 0.25 * dist2)
    irr = light.ambient + falloff * lam_p + light.direction_power * lam_d
    rgb = hits.albedo * irr[:, None] * np.asarray(light.tint)
    rgb = np.where(hits.valid[:, None], rgb, np.asarray(scene.background))
    return np.clip(rgb, 0.0, 1.0)


def shade(
    scene, hits: Hits, o: np.ndarray, d: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """[M, 3] Lambertian radiance in ``[0, 1]``: ambient plus a point and a directional light.

    With ``out`` [M, 3], the radiance is added to it (and ``out`` returned). The elementwise
    work runs in kernels; the two dot products stay numpy's (einsum and BLAS round
    differently from a plain loop), so the result is bit-identical to :func:`shade_numpy`.
    """
    d = np.ascontiguousarray(d, dtype=np.float64)
    o = np.ascontiguousarray(np.broadcast_to(np.asarray(o, dtype=np.float64), d.shape))
    light = scene.lighting
    prim = np.ascontiguousarray(hits.prim)
    to_l = kernels.light_vectors(
        o, d, np.ascontiguousarray(hits.t, np.float64), prim, np.asarray(light.point, np.float64)
    )
    dist2 = np.einsum("ij,ij->i", to_l, to_l)
    kernels.normalise_rows(to_l, dist2)
    dot_p = np.einsum("ij,ij->i", hits.normal, to_l)
    dot_d = hits.normal @ (-light.direction)
    accumulate = out is not None
    if out is None:
        out = np.empty(d.shape)
    return kernels.shade_rows(
        np.ascontiguousarray(hits.albedo, np.float64),
        prim,
        dot_p,
        dot_d,
        dist2,
        float(light.ambient),
        float(light.point_power),
        float(light.direction_power),
        np.asarray(light.tint, np.float64),
        np.asarray(scene.background, np.float64),
        out,
        accumulate,
    )


def camera_rays(camera: Camera, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-space rays through image points.

    Args:
        camera: the camera.
        us: [M] image x coordinates (pixel centre of column j is ``j + 0.5``).
        vs: [M] image y coordinates.

    Returns:
        Origin [3] and directions [M, 3] scaled so that ``t`` along them is camera depth.
    """
    dirs_cam = np.stack(
        [(us - camera.cx) / camera.fx, (vs - camera.cy) / camera.fy, np.ones_like(us)], axis=1
    )
    w2c = np.asarray(camera.world_to_camera, dtype=np.float64)
    rot = w2c[:3, :3]
    origin = -rot.T @ w2c[:3, 3]
    return origin, dirs_cam @ rot  # rows: R^T applied to each camera direction


def render_view(
    scene, camera: Camera, supersample: int = 2, with_depth: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Ray-cast a view exactly, box-filtering ``supersample^2`` rays per pixel.

    Returns:
        image [H, W, 3] in ``[0, 1]`` and, if ``with_depth``, camera depth [H, W] at pixel
        centres (``inf`` where no surface), else None.
    """
    h, w, s = camera.height, camera.width, supersample
    offs = (np.arange(s) + 0.5) / s
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    img = np.zeros((h * w, 3))
    for oy in offs:
        for ox in offs:
            o, d = camera_rays(camera, (jj + ox).ravel(), (ii + oy).ravel())
            shade(scene, cast(scene, o, d), o, d, out=img)
    img /= s * s
    depth = None
    if with_depth:
        o, d = camera_rays(camera, (jj + 0.5).ravel(), (ii + 0.5).ravel())
        depth = cast(scene, o, d).t.reshape(h, w)
    return img.reshape(h, w, 3), depth
