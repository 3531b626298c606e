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


@numba.njit(cache=True, nogil=True, inline="always")
def _safe_inv(x):
    if abs(x) < 1e-12:
        x = 1e-12
    return 1.0 / x


@numba.njit(cache=True, nogil=True, inline="always")
def _entry(kind, center, rot, size, p, ox, oy, oz, dx, dy, dz):
    # Indexes the packed arrays directly: array views per call cost more than the maths.
    # Local ray: R^T (o - c), R^T d.
    px, py, pz = ox - center[p, 0], oy - center[p, 1], oz - center[p, 2]
    lox = rot[p, 0, 0] * px + rot[p, 1, 0] * py + rot[p, 2, 0] * pz
    loy = rot[p, 0, 1] * px + rot[p, 1, 1] * py + rot[p, 2, 1] * pz
    loz = rot[p, 0, 2] * px + rot[p, 1, 2] * py + rot[p, 2, 2] * pz
    ldx = rot[p, 0, 0] * dx + rot[p, 1, 0] * dy + rot[p, 2, 0] * dz
    ldy = rot[p, 0, 1] * dx + rot[p, 1, 1] * dy + rot[p, 2, 1] * dz
    ldz = rot[p, 0, 2] * dx + rot[p, 1, 2] * dy + rot[p, 2, 2] * dz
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
            t1 = (-size[p, k] - o_) * inv
            t2 = (size[p, k] - o_) * inv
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
        cc = lox * lox + loy * loy + loz * loz - size[p, 0] * size[p, 0]
        disc = b * b - 4 * a * cc
        if disc < 0:
            return np.inf
        t = (-b - np.sqrt(disc)) / (2 * a)
        return t if t > EPS else np.inf
    # cylinder along local y
    rad, hh = size[p, 0], size[p, 1]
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
    for cap in range(2):
        y0 = -hh if cap == 0 else hh
        t = (y0 - loy) * inv
        if t > EPS and t < best:
            x = lox + t * ldx
            z = loz + t * ldz
            if x * x + z * z <= rad * rad:
                best = t
    return best


@numba.njit(cache=True, nogil=True)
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
    n = kind.shape[0]
    t_out = np.full(m, np.inf)
    p_out = np.full(m, -1, dtype=np.int64)
    # Per primitive, structure of arrays, so the bounding-sphere tests of one ray vectorise;
    # each test is still exactly ``miss2 > r^2 (1 + 1e-9) + 1e-12`` (no reassociation).
    cx, cy, cz = center[:, 0].copy(), center[:, 1].copy(), center[:, 2].copy()
    thr = np.empty(n)
    for p in range(n):
        thr[p] = radius[p] * radius[p] * (1 + 1e-9) + 1e-12
        if kind[p] == ROOM:
            thr[p] = np.inf  # never skipped
    skip = np.empty(n, dtype=np.bool_)
    for i in range(m):
        lo = after[i] * (1 + 1e-7) + 1e-7
        best, bp = np.inf, -1
        ox, oy, oz = o[i, 0], o[i, 1], o[i, 2]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        dd = dx * dx + dy * dy + dz * dz
        # Bounding-sphere test first: most rays miss most objects.
        for p in range(n):
            qx = cx[p] - ox
            qy = cy[p] - oy
            qz = cz[p] - oz
            qd = qx * dx + qy * dy + qz * dz
            miss2 = qx * qx + qy * qy + qz * qz - qd * qd / dd
            skip[p] = miss2 > thr[p]
        for p in range(n):
            if skip[p] or p == exclude[i]:
                continue
            t = _entry(kind[p], center, rot, size, p, ox, oy, oz, dx, dy, dz)
            if t > lo and t < best:
                best, bp = t, p
        t_out[i], p_out[i] = best, bp
    return t_out, p_out


@numba.njit(cache=True, nogil=True)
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
        c0, c1, c2 = center[p, 0], center[p, 1], center[p, 2]
        s0, s1, s2 = size[p, 0], size[p, 1], size[p, 2]
        r00, r01, r02 = rot[p, 0, 0], rot[p, 0, 1], rot[p, 0, 2]
        r10, r11, r12 = rot[p, 1, 0], rot[p, 1, 1], rot[p, 1, 2]
        r20, r21, r22 = rot[p, 2, 0], rot[p, 2, 1], rot[p, 2, 2]
        wx = o[i, 0] + t[i] * d[i, 0] - c0
        wy = o[i, 1] + t[i] * d[i, 1] - c1
        wz = o[i, 2] + t[i] * d[i, 2] - c2
        lx = r00 * wx + r10 * wy + r20 * wz
        ly = r01 * wx + r11 * wy + r21 * wz
        lz = r02 * wx + r12 * wy + r22 * wz
        nx = ny = nz = 0.0
        k = kind[p]
        if k == BOX or k == ROOM:
            ax, ay, az = abs(lx) / s0, abs(ly) / s1, abs(lz) / s2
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
            if abs(abs(ly) - s1) < abs(rad - s0):
                ny = 1.0 if ly > 0 else -1.0
                face[i] = 2 if ly > 0 else 1
                uv[i, 0], uv[i, 1] = lx + 5.0, lz + 5.0
            else:
                sr = max(rad, 1e-12)
                nx, nz = lx / sr, lz / sr
                uv[i, 0], uv[i, 1] = np.arctan2(lz, lx) * s0, ly
        else:
            nx, ny, nz = lx / s0, ly / s0, lz / s0
            uv[i, 0] = np.arctan2(nz, nx) * s0
            uv[i, 1] = np.arcsin(min(1.0, max(-1.0, ny))) * s0
        gx = r00 * nx + r01 * ny + r02 * nz
        gy = r10 * nx + r11 * ny + r12 * nz
        gz = r20 * nx + r21 * ny + r22 * nz
        if gx * d[i, 0] + gy * d[i, 1] + gz * d[i, 2] > 0:
            gx, gy, gz = -gx, -gy, -gz
        normal[i, 0], normal[i, 1], normal[i, 2] = gx, gy, gz
    return normal, face, uv


@numba.njit(cache=True, nogil=True)
def group_by_texture(prim, face, uv, lut_off, lut, nface, n_tex):
    """Rays grouped by the texture they hit: a counting sort, the same order as a stable
    ``argsort`` of the texture ids (-1 for a miss, first).

    Returns:
        order [M] (ray indices, grouped), bounds [n_tex + 1] (texture k's rays are
        ``order[bounds[k]:bounds[k + 1]]``) and uv [M, 2] gathered in that order.
    """
    m = prim.shape[0]
    tex = np.empty(m, dtype=np.int64)
    count = np.zeros(n_tex + 1, dtype=np.int64)  # slot 0: misses
    for i in range(m):
        p = prim[i]
        if p >= 0:
            k = lut[lut_off[p] + min(face[i], nface[p] - 1)]
        else:
            k = -1
        tex[i] = k
        count[k + 1] += 1
    start = np.zeros(n_tex + 2, dtype=np.int64)
    for k in range(n_tex + 1):
        start[k + 1] = start[k] + count[k]
    bounds = start[1:].copy()
    pos = start[:-1].copy()
    order = np.empty(m, dtype=np.int64)
    for i in range(m):
        j = pos[tex[i] + 1]
        order[j] = i
        pos[tex[i] + 1] = j + 1
    uv_sorted = np.empty((m, 2))
    for j in range(m):
        uv_sorted[j, 0] = uv[order[j], 0]
        uv_sorted[j, 1] = uv[order[j], 1]
    return order, bounds, uv_sorted


@numba.njit(cache=True, nogil=True)
def scatter_rows(dst, order, src, lo):
    """``dst[order[lo + j]] = src[j]`` for every row ``j`` of ``src``."""
    for j in range(src.shape[0]):
        i = order[lo + j]
        for c in range(dst.shape[1]):
            dst[i, c] = src[j, c]


@numba.njit(cache=True, nogil=True)
def light_vectors(o, d, t, prim, point):
    """Shading, part 1: ``point - (o + t d)`` per ray (``t`` taken as 0 where no hit)."""
    m = d.shape[0]
    to_l = np.empty((m, 3))
    for i in range(m):
        tv = t[i] if prim[i] >= 0 else 0.0
        for c in range(3):
            to_l[i, c] = point[c] - (o[i, c] + tv * d[i, c])
    return to_l


@numba.njit(cache=True, nogil=True)
def normalise_rows(v, norm2):
    """Shading, part 2: ``v / sqrt(max(norm2, 1e-12))`` in place."""
    for i in range(v.shape[0]):
        x = norm2[i]
        s = np.sqrt(x if (x >= 1e-12 or x != x) else 1e-12)
        for c in range(3):
            v[i, c] = v[i, c] / s
    return v


@numba.njit(cache=True, nogil=True, inline="always")
def _clip_low(x):
    # numpy's maximum(x, 0): NaN and -0.0 pass through.
    return x if (x >= 0.0 or x != x) else 0.0


@numba.njit(cache=True, nogil=True)
def shade_rows(
    albedo,
    prim,
    dot_p,
    dot_d,
    dist2,
    ambient,
    point_power,
    direction_power,
    tint,
    background,
    out,
    accumulate,
):
    """Shading, part 3: the Lambertian radiance clipped to ``[0, 1]``, written to ``out`` (or
    added to it when ``accumulate``); exactly :func:`phgs_cli.synth.raycast.shade_numpy`'s
    elementwise arithmetic, given its two dot products ``dot_p``, ``dot_d``."""
    for i in range(albedo.shape[0]):
        lam_p = _clip_low(dot_p[i])
        lam_d = _clip_low(dot_d[i])
        falloff = point_power / (1.0 + 0.25 * dist2[i])
        irr = ambient + falloff * lam_p + direction_power * lam_d
        for c in range(3):
            if prim[i] >= 0:
                x = albedo[i, c] * irr * tint[c]
            else:
                x = background[c]
            if x != x:
                y = x
            else:
                y = x if x > 0.0 else 0.0
                y = y if y < 1.0 else 1.0
            if accumulate:
                out[i, c] += y
            else:
                out[i, c] = y
    return out
