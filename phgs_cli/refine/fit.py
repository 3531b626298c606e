"""Test-time fitting: a few Adam steps on the reduced set at the source view.

The training-free counterpart of the learned refiner: the rasterizer's backward gives the
gradient of the source-view error with respect to every kept Gaussian's colour, opacity and
scales, and a few dozen Adam steps pull the reduced set back towards the source image. Means
and rotations stay fixed: one view cannot tell a move along the ray from a change of size, so
they are where a single-view fit overfits first. As with the refiner, the iterate kept is
the one closest to the source image, the set as given included.

The loop runs on the numpy kernels and a numpy Adam (torch's update rule), so the default
``phgs compact`` never imports torch; :func:`fit_source_view_torch` is the same fit through
``torch.autograd`` and ``torch.optim.Adam``, the reference the tests compare against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.raster import DEFAULT_EPS2D

# Adam rates per parameter for a few dozen steps (3DGS trains for 30,000 at 0.0025 / 0.05 /
# 0.005; a short fit takes larger steps on the same scale).
DEFAULT_RATES = {"sh_dc": 0.01, "opacity_logits": 0.05, "log_scales": 0.005}


@dataclass(frozen=True)
class FitOptions:
    """How the source-view fit runs.

    Attributes:
        iterations: Adam steps (0: no fit).
        rates: Adam learning rate per fitted parameter (``sh_dc``, ``opacity_logits``,
            ``log_scales``); a parameter left out stays fixed.
    """

    iterations: int = 20
    rates: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES.items())

    def __post_init__(self):
        if not 0 <= self.iterations <= 10_000:
            raise UsageError(f"fit iterations must be 0..10000, got {self.iterations}")
        for name, rate in self.rates:
            if name not in DEFAULT_RATES:
                raise UsageError(f"cannot fit {name!r}; choose from {', '.join(DEFAULT_RATES)}")
            if not (np.isfinite(rate) and rate > 0):
                raise UsageError(f"fit rate for {name} must be > 0, got {rate}")


@dataclass
class FitResult:
    """The fitted set and how the fit went.

    Attributes:
        gaussians: the set at the iterate kept.
        render: [H, W, 3] its source-view render.
        initial_render: [H, W, 3] the source-view render of the set as given.
        psnr_by_iteration: source-view PSNR before each step and after the last.
        iteration_kept: index into ``psnr_by_iteration``.
    """

    gaussians: GaussianSet
    render: np.ndarray
    initial_render: np.ndarray
    psnr_by_iteration: list[float]
    iteration_kept: int


def fit_source_view(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions | None = None,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
) -> FitResult:
    """Fit colour, opacity and scales of ``gs`` to its source image.

    Args:
        gs: the reduced set.
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        options: iterations and rates.
        eps2d: rasterizer dilation.
        on_step: called with the iteration number after each step.
    """
    from phgs_cli.raster.numpy_api import (
        Settings,
        backward_numpy,
        forward_numpy,
        gaussian_arrays,
    )

    options = options or FitOptions()
    params = gaussian_arrays(gs)  # means, quats, log_scales, opacity_logits, sh
    params[2], params[3] = params[2].copy(), params[3].copy()  # may share gs's memory
    s = Settings.make(camera, gs.sh_degree, eps2d, 0.01, 1e10)
    target = np.ascontiguousarray(image, dtype=np.float32)
    rates = dict(options.rates)
    adam = {k: _Adam(_view(params, k), r) for k, r in rates.items()}
    best_err, best, best_render, first, kept = float("inf"), None, None, None, 0
    history: list[float] = []
    zeros_a = np.zeros(target.shape[:2], np.float32)
    for it in range(options.iterations + 1):
        fwd = forward_numpy(*params, s)
        img = fwd["color"]
        diff = img - target
        e = float(np.mean(np.square(np.clip(img, 0.0, 1.0) - target, dtype=np.float64)))
        history.append(float("inf") if e == 0 else -10.0 * float(np.log10(e)))
        if first is None:
            first = img.copy()
        finite = all(np.isfinite(_view(params, k)).all() for k in rates)
        if finite and e < best_err:
            best_err, best_render, kept = e, img.copy(), it
            best = {k: _view(params, k).copy() for k in rates}
        if it == options.iterations:
            break
        v_color = (2.0 / diff.size) * diff  # d mean((img - target)^2) / d img
        grads = backward_numpy(params, fwd, v_color, zeros_a, zeros_a, s)
        for k, opt in adam.items():
            opt.step(_view(params, k), _view(grads, k))
        if on_step is not None:
            on_step(it + 1)
    return _result(gs, best, best_render, first, history, kept)


def _view(arrays: list[np.ndarray], name: str) -> np.ndarray:
    """The part of ``arrays`` (gaussian_arrays order, or gradients shaped alike) that holds
    ``name``, as a view: SH DC is coefficient 0 of the SH array."""
    if name == "sh_dc":
        return arrays[4][:, 0, :]
    return arrays[{"log_scales": 2, "opacity_logits": 3}[name]]


class _Adam:
    """torch.optim.Adam's update (defaults betas 0.9 / 0.999, eps 1e-8) on one float32 array."""

    def __init__(self, like: np.ndarray, lr: float, betas=(0.9, 0.999), eps=1e-8):
        self.m = np.zeros(like.shape, np.float32)
        self.v = np.zeros(like.shape, np.float32)
        self.lr, self.b1, self.b2, self.eps, self.t = lr, betas[0], betas[1], eps, 0

    def step(self, p: np.ndarray, grad: np.ndarray) -> None:
        """Update ``p`` in place from ``grad`` (same shape, any float dtype)."""
        self.t += 1
        g = grad.astype(np.float32, copy=False)
        self.m *= self.b1
        self.m += (1.0 - self.b1) * g
        self.v *= self.b2
        self.v += (1.0 - self.b2) * (g * g)
        c1 = 1.0 - self.b1**self.t
        c2 = 1.0 - self.b2**self.t
        denom = np.sqrt(self.v) / np.float32(np.sqrt(c2)) + np.float32(self.eps)
        p -= np.float32(self.lr / c1) * (self.m / denom)


def _result(gs, best, best_render, first, history, kept) -> FitResult:
    """The FitResult of a run: ``gs`` itself unless an iterate after the first was best."""
    if best is None or kept == 0:  # iterate 0 was best, or no iterate was finite
        return FitResult(gs, first, first, history, 0)

    def back(name):
        return np.asarray(best[name]).astype(getattr(gs, name).dtype, copy=False)

    out = replace(gs, **{k: back(k) for k in best})
    return FitResult(out, best_render, first, history, kept)


def fit_source_view_torch(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions | None = None,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
) -> FitResult:
    """:func:`fit_source_view` through ``torch.autograd`` and ``torch.optim.Adam`` (slower)."""
    import torch

    from phgs_cli.refine.refine import make_renderer, refinable_tensors

    options = options or FitOptions()
    p, sh_rest = refinable_tensors(gs)
    render = make_renderer(camera, sh_rest, eps2d)
    target = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))
    rates = dict(options.rates)
    fitted = {k: p[k].clone().requires_grad_(True) for k in rates}
    opt = torch.optim.Adam([{"params": [fitted[k]], "lr": r} for k, r in rates.items()])
    best_err, best, best_render, first, kept = float("inf"), None, None, None, 0
    history: list[float] = []
    for it in range(options.iterations + 1):
        current = {**p, **fitted}
        img = render(current)
        err = torch.mean((img.clamp(0.0, 1.0) - target) ** 2)
        e = float(err.detach())
        history.append(float("inf") if e == 0 else -10.0 * float(np.log10(e)))
        if first is None:
            first = img.detach().numpy()
        finite = all(bool(torch.isfinite(v).all()) for v in fitted.values())
        if finite and e < best_err:
            best_err, best_render = e, img.detach().numpy()
            best = {k: v.detach().clone() for k, v in fitted.items()}
            kept = it
        if it == options.iterations:
            break
        opt.zero_grad(set_to_none=True)
        torch.mean((img - target) ** 2).backward()
        opt.step()
        if on_step is not None:
            on_step(it + 1)
    best = None if best is None else {k: v.numpy() for k, v in best.items()}
    return _result(gs, best, best_render, first, history, kept)
