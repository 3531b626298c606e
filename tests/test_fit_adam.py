"""The fit's compiled Adam step against torch.optim.Adam."""

from __future__ import annotations

import numpy as np
import pytest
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


def test_the_step_returns_what_it_moved_and_the_largest_growth():
    # The kernel leaves each element's step in the gradient (p went down by it); the fit's
    # tile lists budget the largest increase the step returns.
    from phgs_cli.fit.loop import _Adam

    rng = np.random.default_rng(1)
    p = rng.normal(size=(500, 3)).astype(np.float32)
    adam = _Adam(p, 0.05)
    for _ in range(3):
        before = p.copy()
        g = rng.normal(size=p.shape)
        grown = adam.step(p, g)
        np.testing.assert_array_equal(p, before - g.astype(np.float32))
        assert grown == pytest.approx(float((p.astype(np.float64) - before).max()), abs=1e-6)
        assert 0.0 < grown <= 0.05 * 1.01  # Adam's steps are about the rate at first
    assert _Adam(p, 0.05).step(p, np.zeros(p.shape)) == 0.0
