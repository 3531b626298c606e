"""The fit's Adam step as one compiled pass (torch.optim.Adam's rule, float32 moments)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Gradients are capped here: a huge Gaussian's footprint gradient squares past float32 in the
# second moment, and Adam's step depends on g / sqrt(v), not on g's size.
MAX_GRAD = 1e18


@njit(cache=True, nogil=True, error_model="numpy")
def adam_range(lo, hi, p, g, m, v, step, b1, b2, eps, sqrt_c2):
    """Elements ``lo .. hi - 1`` of one Adam step, in place.

    Args:
        p: [M] float32 parameters; g: [M] float64 gradient, overwritten with the step taken
            (``p`` went down by ``g``: the fit's tile lists budget each parameter's growth).
        m, v: [M] float32 moments.
        step: ``lr / (1 - b1^t)``; sqrt_c2: ``sqrt(1 - b2^t)``.
    """
    f1, f2 = np.float32(b1), np.float32(b2)
    k1, k2 = np.float32(1.0 - b1), np.float32(1.0 - b2)
    fs, fe, fc = np.float32(step), np.float32(eps), np.float32(sqrt_c2)
    cap = np.float32(MAX_GRAD)
    for i in range(lo, hi):
        gi = min(max(np.float32(g[i]), -cap), cap)
        mi = f1 * m[i] + k1 * gi
        vi = f2 * v[i] + k2 * (gi * gi)
        m[i] = mi
        v[i] = vi
        d = fs * (mi / (np.float32(math.sqrt(vi)) / fc + fe))
        p[i] -= d
        g[i] = d
