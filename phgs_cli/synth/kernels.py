"""Numba twin of the numpy ray–primitive intersection in :mod:`phgs_cli.synth.primitives`.

The numpy version computes every primitive's entry distance for every ray (a [P, M] array);
this kernel keeps only the nearest one per ray, which is what generation needs, and is several
times faster. Tests check the two agree.
"""

from __future__ import annotations

import numba
import numpy as np

from phgs_cli.synth.primitives import EPS, Box, Cylinder, Sphere

BOX, ROOM, CYLINDER, SPHERE = 0, 1, 2, 3


def pack(primitives) -> tuple[np.ndarray, ...]:
    """Primitive parameters as flat arrays.

    Returns:
        kind [P], center [P, 3], rotation [P, 3, 3], size [P, 3], bounding radius [P].
    """
    n = len(primitives)
    kind = np.zeros(n, dtype=np.int64)
    center = np.zeros((n, 3))
    rot = np.zeros((n, 3, 3))
    size = np.zeros((n, 3))
    radius = np.zeros(n)
    for i, p in enumerate(primitives):
        center[i], rot[i] = p.center, p.rotation
        radius[i] = p.bounding_radius()
        if isinstance(p, Box):
            kind[i] = ROOM if p.inside else BOX
            size[i] = p.half
        elif isinstance(p, Cylinder):
            kind[i] = CYLINDER
            size[i] = (p.radius, p.half_height, 0.0)
        elif isinstance(p, Sphere):
            kind[i] = SPHERE
            size[i] = (p.radius, 0.0, 0.0)
        else:
            raise TypeError(f"no kernel for {type(p).__name__}")
    return kind, center, rot, size, radius


@numba.njit(cache=True, inline="always")
def _safe_inv(x):
    if abs(x) < 1e-12:
        x = 1e-12
    return 1.0 / x


@numba.njit(cache=True)
def _entry(kind, c, r, s, ox, oy, oz, dx, dy, dz):
    # Local ray: R^T (o - c), R^T d.
    px, py, pz = ox - c[0], oy - c[1], oz - c[2]
    lox = r[0, 0] * px + r[1, 0] * py + r[2, 0] * pz
    loy = r[0, 1] * px + r[1, 1] * py + r[2, 1] * pz
    loz = r[0, 2] * px + r[1, 2] * py + r[2, 2] * pz
    ldx = r[0, 0] * dx + r[1, 0] * dy + r[2, 0] * dz
    ldy = r[0, 1] * dx + r[1, 1] * dy + r[2, 1] * dz
    ldz = r[0, 2] * dx + r[1, 2] * dy + r[2, 2] * dz
    if kind == BOX or kind == ROOM:
        tmin, tmax = -np.inf, np.inf
        for k in range(3):
            if k == 0:
                o_, d_ = lox, ldx
            elif k == 1:
                o_, d_ = loy, ldy
            else:
                o_, d_ = loz, ldz
            inv = _safe_inv(d_)
            t1 = (-s[k] - o_) * inv
            t2 = (s[k] - o_) * inv
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > tmin:
                tmin = t1
            if t2 < tmax:
                tmax = t2
        if tmin > tmax:
            return np.inf
        t = tmax if kind == ROOM else tmin
        return t if t > EPS else np.inf
    if kind == SPHERE:
        a = ldx * ldx + ldy * ldy + ldz * ldz
        b = 2 * (lox * ldx + loy * ldy + loz * ldz)
        cc = lox * lox + loy * loy + loz * loz - s[0] * s[0]
        disc = b * b - 4 * a * cc
        if disc < 0:
            return np.inf
        t = (-b - np.sqrt(disc)) / (2 * a)
        return t if t > EPS else np.inf
    # cylinder along local y
    rad, hh = s[0], s[1]
    best = np.inf
    a = ldx * ldx + ldz * ldz
    if a > 1e-12:
        b = 2 * (lox * ldx + loz * ldz)
        cc = lox * lox + loz * loz - rad * rad
        disc = b * b - 4 * a * cc
        if disc >= 0:
            t = (-b - np.sqrt(disc)) / (2 * a)
            y = loy + t * ldy
            if t > EPS and abs(y) <= hh:
                best = t
    inv = _safe_inv(ldy)
    for y0 in (-hh, hh):
        t = (y0 - loy) * inv
        if t > EPS and t < best:
            x = lox + t * ldx
            z = loz + t * ldz
            if x * x + z * z <= rad * rad:
                best = t
    return best


@numba.njit(cache=True)
def nearest_hit(kind, center, rot, size, radius, o, d, after, exclude):
    """Nearest entry per ray.

    Args:
        kind, center, rot, size, radius: from :func:`pack`.
        o: [M, 3] origins; d: [M, 3] directions.
        after: [M] only hits with ``t > after * (1 + 1e-7) + 1e-7`` count (``-inf``: all).
        exclude: [M] primitive index to skip per ray (-1: none).

    Returns:
        t [M] (``inf``: none) and prim [M] (-1: none).
    """
    m = o.shape[0]
    t_out = np.full(m, np.inf)
    p_out = np.full(m, -1, dtype=np.int64)
    for i in range(m):
        lo = after[i] * (1 + 1e-7) + 1e-7
        best, bp = np.inf, -1
        dd = d[i, 0] * d[i, 0] + d[i, 1] * d[i, 1] + d[i, 2] * d[i, 2]
        for p in range(kind.shape[0]):
            if p == exclude[i]:
                continue
            if kind[p] != ROOM:
                # Bounding-sphere test first: most rays miss most objects.
                qx = center[p, 0] - o[i, 0]
                qy = center[p, 1] - o[i, 1]
                qz = center[p, 2] - o[i, 2]
                qd = qx * d[i, 0] + qy * d[i, 1] + qz * d[i, 2]
                miss2 = qx * qx + qy * qy + qz * qz - qd * qd / dd
                if miss2 > radius[p] * radius[p] * (1 + 1e-9) + 1e-12:
                    continue
            t = _entry(
                kind[p],
                center[p],
                rot[p],
                size[p],
                o[i, 0],
                o[i, 1],
                o[i, 2],
                d[i, 0],
                d[i, 1],
                d[i, 2],
            )
            if t > lo and t < best:
                best, bp = t, p
        t_out[i], p_out[i] = best, bp
    return t_out, p_out


@numba.njit(cache=True)
def surface_info(kind, center, rot, size, radius, o, d, t, prim):
    """Twin of the primitives' ``surface``: normal (facing the ray), face and uv per hit.

    Args:
        kind, center, rot, size, radius: from :func:`pack`.
        o, d: [M, 3] rays; t: [M] hit parameters; prim: [M] primitive hit (-1: none).

    Returns:
        normal [M, 3] world, unit, facing the ray (zeros where no hit); face [M]; uv [M, 2].
    """
    m = o.shape[0]
    normal = np.zeros((m, 3))
    face = np.zeros(m, dtype=np.int64)
    uv = np.zeros((m, 2))
    for i in range(m):
        p = prim[i]
        if p < 0:
            continue
        c, r, s = center[p], rot[p], size[p]
        wx = o[i, 0] + t[i] * d[i, 0] - c[0]
        wy = o[i, 1] + t[i] * d[i, 1] - c[1]
        wz = o[i, 2] + t[i] * d[i, 2] - c[2]
        lx = r[0, 0] * wx + r[1, 0] * wy + r[2, 0] * wz
        ly = r[0, 1] * wx + r[1, 1] * wy + r[2, 1] * wz
        lz = r[0, 2] * wx + r[1, 2] * wy + r[2, 2] * wz
        nx = ny = nz = 0.0
        k = kind[p]
        if k == BOX or k == ROOM:
            ax, ay, az = abs(lx) / s[0], abs(ly) / s[1], abs(lz) / s[2]
            if ax >= ay and ax >= az:
                axis, val = 0, lx
            elif ay >= az:
                axis, val = 1, ly
            else:
                axis, val = 2, lz
            sign = 1.0 if val >= 0 else -1.0
            if axis == 0:
                nx, u, v = sign, lz, ly
            elif axis == 1:
                ny, u, v = sign, lx, lz
            else:
                nz, u, v = sign, lx, ly
            if k == ROOM:
                nx, ny, nz = -nx, -ny, -nz
            f = axis * 2 + (1 if sign > 0 else 0)
            face[i] = f
            uv[i, 0], uv[i, 1] = u + f * 3.7, v + f * 3.7
        elif k == CYLINDER:
            rad = np.sqrt(lx * lx + lz * lz)
            if abs(abs(ly) - s[1]) < abs(rad - s[0]):
                ny = 1.0 if ly > 0 else -1.0
                face[i] = 2 if ly > 0 else 1
                uv[i, 0], uv[i, 1] = lx + 5.0, lz + 5.0
            else:
                sr = max(rad, 1e-12)
                nx, nz = lx / sr, lz / sr
                uv[i, 0], uv[i, 1] = np.arctan2(lz, lx) * s[0], ly
        else:
            nx, ny, nz = lx / s[0], ly / s[0], lz / s[0]
            uv[i, 0] = np.arctan2(nz, nx) * s[0]
            uv[i, 1] = np.arcsin(min(1.0, max(-1.0, ny))) * s[0]
        gx = r[0, 0] * nx + r[0, 1] * ny + r[0, 2] * nz
        gy = r[1, 0] * nx + r[1, 1] * ny + r[1, 2] * nz
        gz = r[2, 0] * nx + r[2, 1] * ny + r[2, 2] * nz
        if gx * d[i, 0] + gy * d[i, 1] + gz * d[i, 2] > 0:
            gx, gy, gz = -gx, -gy, -gz
        normal[i, 0], normal[i, 1], normal[i, 2] = gx, gy, gz
    return normal, face, uv
