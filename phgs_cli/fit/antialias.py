"""Footprints widened to the source view's pixel: Mip-Splatting's 3D smoothing filter.

A backbone's Gaussians are fitted to one view, and many are smaller than a pixel there; in a
file rendered without 2D dilation (SHARP layout, eps2d 0) nearly all are. At the source view
that is harmless; at a novel view each one samples the image at a single point, and the
render aliases. The fit widens every reduced set, dilated or not, before it starts
(``FitOptions.antialias``, :mod:`phgs_cli.fit`); 0 turns the widening off.

Mip-Splatting (Yu et al., CVPR 2024) bounds every Gaussian's size from below by the sampling
rate of the views it was trained from: it adds an isotropic variance of ``s * (z / f)^2`` to
each covariance (``z`` the depth, ``f`` the focal length in pixels, ``s``
= 0.2 px^2), which a rotation leaves unchanged: ``R diag(s_i^2) R^T + v I`` is
``R diag(s_i^2 + v) R^T``. Here the one view is the source camera and the widening is given
as a standard deviation in its pixels.

Opacity is scaled by the ratio of the two largest scales' products before and after, so a
Gaussian covers what it covered: Mip-Splatting's ratio of the 3D determinants would also
count the smallest axis, which for the flat surfels of a backbone's output is far below a
pixel, and would make them all but vanish.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet, logit, sigmoid
from phgs_cli.io.camera import Camera

# Standard deviation, in source-view pixels, of the widening a reduced set gets by default:
# near Mip-Splatting's sqrt(0.2) = 0.45 px, and the best of 0.3 / 0.5 / 0.8 px at the target
# views of SHARP-layout train scenes (docs/how-it-works.md).
DEFAULT_ANTIALIAS_PX = 0.5
# Sets kept to at most COARSE_KEEP_RATIO of the dense file are widened by COARSE_ANTIALIAS_PX
# instead: wider scores higher at their target views on every layout measured. At r = 0.5
# the fit of a 1 px widening of a file without dilation ends below the reduced set at the
# source view and is dropped, while on dilated files 1 px still scores higher at r = 0.5
# on the photograph scenes and level on the generated ones, so there it reaches
# DILATED_COARSE_KEEP_RATIO (docs/how-it-works.md).
COARSE_ANTIALIAS_PX = 1.0
COARSE_KEEP_RATIO = 0.25
DILATED_COARSE_KEEP_RATIO = 0.5
# Sets kept to more than UNDILATED_MAX_KEEP_RATIO of a file rendered without dilation (eps2d
# 0) are not widened by default: there the widened set's fit ended below the set as given at
# the source view, and was dropped for a fit of the set as given, on every scene measured
# (benchmarks/results/antialias_undilated_high_keep.md); the widened fit was spent time.
UNDILATED_MAX_KEEP_RATIO = 0.5


def default_antialias(ratio: float, eps2d: float | None = None) -> float:
    """The widening (source-view pixels) of a set kept to ``ratio`` of its dense file
    (``eps2d``: the file's dilation, None where not known): ``COARSE_ANTIALIAS_PX`` up to
    ``COARSE_KEEP_RATIO`` (``DILATED_COARSE_KEEP_RATIO`` where ``eps2d`` > 0), else
    ``DEFAULT_ANTIALIAS_PX``, and none above ``UNDILATED_MAX_KEEP_RATIO`` where it is 0."""
    if eps2d == 0 and ratio > UNDILATED_MAX_KEEP_RATIO:
        return 0.0
    coarse = DILATED_COARSE_KEEP_RATIO if eps2d else COARSE_KEEP_RATIO
    return COARSE_ANTIALIAS_PX if ratio <= coarse else DEFAULT_ANTIALIAS_PX


def antialias_width(
    asked: float | None, n_reduced: int, n_dense: int | None, eps2d: float | None = None
) -> float:
    """The widening the fit applies: ``asked``, or where None the default for the keep ratio
    ``n_reduced / n_dense`` and dilation ``eps2d`` (no dense set known:
    :data:`DEFAULT_ANTIALIAS_PX`)."""
    if asked is not None:
        return asked
    if not n_dense:
        return DEFAULT_ANTIALIAS_PX
    return default_antialias(n_reduced / n_dense, eps2d)


def widen_footprints(gs: GaussianSet, camera: Camera, sigma_px: float) -> GaussianSet:
    """``gs`` with every covariance widened by ``sigma_px`` source-view pixels (module doc).

    Args:
        gs: the set, its means in the frame ``camera.world_to_camera`` maps from.
        camera: the view whose pixel sets the size (the source camera).
        sigma_px: standard deviation of the isotropic widening, in pixels at each Gaussian's
            depth; 0 returns ``gs`` itself.

    Returns:
        The set with new ``log_scales`` [N, 3] and ``opacity_logits`` [N], float32.
    """
    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise UsageError(f"antialias width must be a finite number >= 0, got {sigma_px}")
    if sigma_px == 0 or len(gs) == 0:
        return gs
    w2c = np.asarray(camera.world_to_camera, dtype=np.float64)
    means = gs.means.astype(np.float64)
    z = means @ w2c[2, :3] + w2c[2, 3]
    # Behind or at the camera a Gaussian is culled anyway; keep its size finite.
    sigma = sigma_px * np.maximum(z, 1e-6) / camera.fx
    scales = np.exp(gs.log_scales.astype(np.float64))
    wide = np.sqrt(scales**2 + sigma[:, None] ** 2)
    s_old, s_new = np.sort(scales, axis=1), np.sort(wide, axis=1)
    coverage = (s_old[:, 1] * s_old[:, 2]) / (s_new[:, 1] * s_new[:, 2])
    alpha = sigmoid(gs.opacity_logits.astype(np.float64)) * coverage
    return replace(
        gs,
        log_scales=np.log(wide).astype(np.float32),
        opacity_logits=logit(alpha).astype(np.float32),
    )
