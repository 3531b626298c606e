"""Real spherical harmonics up to degree 3 for numba kernels: values and direction gradients.

Basis order and constants are gsplat's (Sloan's "fast" forms). The gradient is of these
polynomials in the unit direction's components; callers project it through the normalisation,
which removes the radial part where the fast forms differ from other equivalent forms.
"""

from __future__ import annotations

from numba import njit

from phgs_cli.raster import consts

C0, C1 = consts.SH_C0, consts.SH_C1
C2XY, C2ZZ, C2K, C2XX = consts.SH_C2_XY, consts.SH_C2_ZZ, consts.SH_C2_K, consts.SH_C2_XX
C3A, C3B, C3C1, C3C0 = consts.SH_C3_A, consts.SH_C3_B, consts.SH_C3_C1, consts.SH_C3_C0
C3D1, C3D0 = consts.SH_C3_D1, consts.SH_C3_D0


@njit(cache=True, inline="always")
def sh_basis(x, y, z):
    """The 16 basis values (degrees 0-3) at unit direction (x, y, z), as a tuple.

    All 16 are computed whatever the degree: a fixed-size tuple keeps the kernels free of
    per-Gaussian allocations, and callers read only the first (degree+1)^2.
    """
    zz = -C3C1 * z * z + C3C0
    return (
        C0,
        -C1 * y,
        C1 * z,
        -C1 * x,
        C2XY * x * y,
        -C2XY * y * z,
        C2ZZ * z * z - C2K,
        -C2XY * x * z,
        C2XX * (x * x - y * y),
        -C3A * y * (3.0 * x * x - y * y),
        2.0 * C3B * x * y * z,
        zz * y,
        z * (C3D1 * z * z - C3D0),
        zz * x,
        C3B * z * (x * x - y * y),
        -C3A * x * (x * x - 3.0 * y * y),
    )


@njit(cache=True, inline="always")
def _vk(sh, i, k, vr, vg, vb):
    return sh[i, k, 0] * vr + sh[i, k, 1] * vg + sh[i, k, 2] * vb


@njit(cache=True, inline="always")
def sh_basis_vjp(degree, x, y, z, sh, i, vr, vg, vb):
    """Gradient of ``sum_k v_k * basis_k(x, y, z)`` with respect to (x, y, z).

    ``v_k = sh[i, k] . (vr, vg, vb)`` is the upstream gradient of basis function k, for the
    colour gradient ``(vr, vg, vb)`` of Gaussian ``i`` with coefficients ``sh`` [N, K, 3].

    Returns:
        ``(gx, gy, gz)``.
    """
    gx = 0.0
    gy = 0.0
    gz = 0.0
    if degree < 1:
        return gx, gy, gz
    gy -= C1 * _vk(sh, i, 1, vr, vg, vb)
    gz += C1 * _vk(sh, i, 2, vr, vg, vb)
    gx -= C1 * _vk(sh, i, 3, vr, vg, vb)
    if degree < 2:
        return gx, gy, gz
    gx += C2XY * y * _vk(sh, i, 4, vr, vg, vb)
    gy += C2XY * x * _vk(sh, i, 4, vr, vg, vb)
    gy -= C2XY * z * _vk(sh, i, 5, vr, vg, vb)
    gz -= C2XY * y * _vk(sh, i, 5, vr, vg, vb)
    gz += 2.0 * C2ZZ * z * _vk(sh, i, 6, vr, vg, vb)
    gx -= C2XY * z * _vk(sh, i, 7, vr, vg, vb)
    gz -= C2XY * x * _vk(sh, i, 7, vr, vg, vb)
    gx += 2.0 * C2XX * x * _vk(sh, i, 8, vr, vg, vb)
    gy -= 2.0 * C2XX * y * _vk(sh, i, 8, vr, vg, vb)
    if degree < 3:
        return gx, gy, gz
    gx += -C3A * 6.0 * x * y * _vk(sh, i, 9, vr, vg, vb)
    gy += -C3A * (3.0 * x * x - 3.0 * y * y) * _vk(sh, i, 9, vr, vg, vb)
    k10 = 2.0 * C3B
    gx += k10 * y * z * _vk(sh, i, 10, vr, vg, vb)
    gy += k10 * x * z * _vk(sh, i, 10, vr, vg, vb)
    gz += k10 * x * y * _vk(sh, i, 10, vr, vg, vb)
    zz = -C3C1 * z * z + C3C0
    gy += zz * _vk(sh, i, 11, vr, vg, vb)
    gz += -2.0 * C3C1 * z * y * _vk(sh, i, 11, vr, vg, vb)
    gz += (3.0 * C3D1 * z * z - C3D0) * _vk(sh, i, 12, vr, vg, vb)
    gx += zz * _vk(sh, i, 13, vr, vg, vb)
    gz += -2.0 * C3C1 * z * x * _vk(sh, i, 13, vr, vg, vb)
    gx += 2.0 * C3B * z * x * _vk(sh, i, 14, vr, vg, vb)
    gy += -2.0 * C3B * z * y * _vk(sh, i, 14, vr, vg, vb)
    gz += C3B * (x * x - y * y) * _vk(sh, i, 14, vr, vg, vb)
    gx += -C3A * (3.0 * x * x - 3.0 * y * y) * _vk(sh, i, 15, vr, vg, vb)
    gy += C3A * 6.0 * x * y * _vk(sh, i, 15, vr, vg, vb)
    return gx, gy, gz
