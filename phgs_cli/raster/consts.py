"""Constants shared by the fast kernels and the PyTorch reference (gsplat 1.5.3's values)."""

TILE = 16
ALPHA_MIN = 1.0 / 255.0  # gsplat's ALPHA_THRESHOLD: smaller alphas are skipped
ALPHA_MAX = 0.999  # alpha clamp, keeps 1 - alpha away from 0 for the backward division
T_MIN = 1e-4  # a pixel stops once its transmittance would fall to this or below
EXTEND = 3.33  # radius in standard deviations
CLIP = 1.3  # Jacobian clipping at 1.3 x the half field of view
DEPTH_ALPHA_EPS = 1e-10  # expected depth = sum(w z) / max(alpha, this), as gsplat's "ED"

# Real SH basis constants (Sloan, "Efficient Spherical Harmonic Evaluation", as gsplat).
SH_C0 = 0.28209479177387814
SH_C1 = 0.48860251190292
SH_C2_XY = 1.0925484305920792  # 2 * 0.5462742152960396
SH_C2_ZZ = 0.9461746957575601
SH_C2_K = 0.3153915652525201
SH_C2_XX = 0.5462742152960396
SH_C3_A = 0.5900435899266435
SH_C3_B = 1.445305721320277
SH_C3_C1 = 2.285228997322329
SH_C3_C0 = 0.4570457994644658
SH_C3_D1 = 1.865881662950577
SH_C3_D0 = 1.119528997770346

# 2D dilation added to every projected covariance (pixels^2): 3DGS and gsplat use 0.3;
# SHARP renders without it.
DEFAULT_EPS2D = 0.3
SHARP_EPS2D = 0.0

# Clipping planes (docs/conventions.md): Gaussians nearer than NEAR or farther than FAR are culled.
NEAR, FAR = 0.01, 1e10
