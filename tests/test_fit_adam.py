"""The fit's compiled Adam step against torch.optim.Adam."""

from __future__ import annotations

import numpy as np
import torch

from phgs_cli.fit.adam import adam_range
from phgs_cli.parallel import for_ranges


def test_the_compiled_adam_step_follows_torch_for_many_steps():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(1000, 3)).astype(np.float32)
    p0 = p.copy()
    ref = torch.tensor(p.copy(), requires_grad=True)
    opt = torch.optim.Adam([ref], lr=0.05)
    m = np.zeros(p.size, np.float32)
    v = np.zeros(p.size, np.float32)
    for t in range(1, 31):
        g = rng.normal(size=p.shape) * (0.1 + t % 3)  # float64, as the kernels' gradients
        opt.zero_grad()
        ref.grad = torch.tensor(g.astype(np.float32))
        opt.step()
        c1, c2 = 1 - 0.9**t, 1 - 0.999**t
        for_ranges(adam_range, p.size, p.reshape(-1), g.reshape(-1), m, v, 0.05 / c1, 0.9,
                   0.999, 1e-8, np.sqrt(c2))  # fmt: skip
    assert np.abs(p - p0).max() > 0.5  # the steps went somewhere
    np.testing.assert_allclose(p, ref.detach().numpy(), rtol=1e-5, atol=1e-5)
