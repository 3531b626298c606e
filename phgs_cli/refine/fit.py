"""Test-time fitting: a few Adam steps on the reduced set at the source view and beside it.

The training-free counterpart of the learned refiner: the rasterizer's backward gives the
gradient of the image error with respect to every kept Gaussian's colour, opacity and scales,
and a few dozen Adam steps pull the reduced set back towards its targets. Means and rotations
stay fixed: one view cannot tell a move along the ray from a change of size.

The targets are the source image at the source camera and, at a few cameras moved a short way
beside it, the dense set's own renders. Fitted to the source view alone, the reduced set learns
that one view (on SHARP-layout scenes it then scores below the unfitted merge at novel views);
the dense set's renders beside it say what the reduction should still look like off the
source view, which it must not trade away for the last fraction of a dB at the source. The
steps visit the views in turn, so a step costs one render whatever the number of views.

The image terms leave a Gaussian's size all but free where it barely changes the picture
(overlapped by others, behind a surface, inside a flat patch), and every pixel of extent costs
the renderer a tile at every view. A small pull on each Gaussian's extent in source-view
pixels (the footprint term) makes those Gaussians as small as the image allows: on Flash3D-
layout scenes at r = 0.5 it takes the 0.5 px widening's 2.5% of extra Gaussian-tile pairs back
and keeps most of what the widening gains at novel views.

Where the image terms are exactly zero at every view the fit renders (a Gaussian behind the
surfaces from all of them, inside all of their frusta), nothing opposes that pull, yet 20
Adam steps at the scales' rate make such a Gaussian only about 10% smaller; once the fit
ends it is scaled by ``UNSEEN_SHRINK`` at once. The renders at those views stay the same
bit for bit (:mod:`phgs_cli.raster.visibility`); a renderer walks such a Gaussian wherever
it lies in front of a tile's slowest pixel, and a smaller one lies in fewer tiles.

The iterate kept is the one closest to the source image among those rendered at the source
view, the set as given included, so the fit never writes a set that matches the source image
worse than the reduction it started from.

The loop runs on the numpy kernels and a numpy Adam (torch's update rule), so the default
``phgs compact`` never imports torch; ``backend="torch"`` runs the same fit through
``torch.autograd`` and ``torch.optim.Adam``, the reference the tests compare against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.evaluate.metrics import psnr_of_mse
from phgs_cli.gaussians import GaussianSet, quat_to_rotmat
from phgs_cli.io.camera import Camera
from phgs_cli.profiling import span
from phgs_cli.raster import DEFAULT_EPS2D, FAR, NEAR
from phgs_cli.refine.antialias import DEFAULT_ANTIALIAS_PX, widen_footprints

# Adam rates per parameter for a few dozen steps (3DGS trains for 30,000 at 0.0025 / 0.05 /
# 0.005; a short fit takes larger steps on the same scale).
DEFAULT_RATES = {"sh_dc": 0.01, "opacity_logits": 0.05, "log_scales": 0.005}
# Directions (camera frame) of the views beside the source: right, left, down, up, back,
# forward. Four sideways views see round every edge the source view sees.
_NEARBY_DIRECTIONS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
MAX_NEARBY_VIEWS = len(_NEARBY_DIRECTIONS)
MAX_ANTIALIAS_PX = 4.0
# Weight of the footprint term: one source-view pixel more extent on one Gaussian costs as much
# as this much more squared error on one image sample. Of 1e-4 / 3e-4 / 1e-3 / 2e-3 / 1e-2 on
# Flash3D-layout and slambook2 scenes at r = 0.5, the weakest that leaves fewer Gaussian-tile
# pairs than splat-transform's output with the widening on (1e-3: as many; 1e-2: -0.15 dB).
DEFAULT_FOOTPRINT_WEIGHT = 2e-3
# Scale factor for the Gaussians no fit view shows, under the footprint term (module doc).
# On two Flash3D-layout and two slambook2 scenes at r = 0.5, 0.5 / 0.25 / 0.1 left the
# target-view PSNR the same to 4 decimals and walked 1.0-1.9% / 1.3-2.3% / 1.4-2.5% fewer
# kernel entries than none.
UNSEEN_SHRINK = 0.25


@dataclass(frozen=True)
class FitOptions:
    """How the fit runs.

    Attributes:
        iterations: Adam steps (0: no fit).
        rates: Adam learning rate per fitted parameter (``sh_dc``, ``opacity_logits``,
            ``log_scales``); a parameter left out stays fixed.
        nearby_views: cameras beside the source whose target is the dense set's render
            (0..6; 0 fits the source view alone).
        baseline: how far those cameras move, as a share of the dense set's median depth
            in the source camera.
        supersample: the dense set's renders beside the source are made at this many
            samples per pixel side and averaged; None: 2 for renders without dilation
            (eps2d 0, SHARP-layout files), whose sub-pixel Gaussians alias, else 1 (the
            dilation already blurs each Gaussian over a pixel).
        antialias: standard deviation, in source-view pixels, by which every Gaussian is
            widened before the fit (:mod:`phgs_cli.refine.antialias`; 0: none).
        footprint: weight of the footprint term (module doc): the loss adds ``footprint``
            times the set's summed extent in source-view pixels (:func:`footprint_rates`)
            over the number of image samples; 0: none. Acts through the scales only.
    """

    iterations: int = 20
    rates: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES.items())
    nearby_views: int = 4
    baseline: float = 0.1
    supersample: int | None = None
    antialias: float = DEFAULT_ANTIALIAS_PX
    footprint: float = DEFAULT_FOOTPRINT_WEIGHT

    def __post_init__(self):
        if not 0 <= self.iterations <= 10_000:
            raise UsageError(f"fit iterations must be 0..10000, got {self.iterations}")
        for name, rate in self.rates:
            if name not in DEFAULT_RATES:
                raise UsageError(f"cannot fit {name!r}; choose from {', '.join(DEFAULT_RATES)}")
            if not (np.isfinite(rate) and rate > 0):
                raise UsageError(f"fit rate for {name} must be > 0, got {rate}")
        if not 0 <= self.nearby_views <= MAX_NEARBY_VIEWS:
            raise UsageError(
                f"fit nearby views must be 0..{MAX_NEARBY_VIEWS}, got {self.nearby_views}"
            )
        if not (np.isfinite(self.baseline) and 0 < self.baseline <= 1):
            raise UsageError(f"fit baseline must be in (0, 1], got {self.baseline}")
        if self.supersample not in (None, 1, 2, 3, 4):
            raise UsageError(f"fit supersample must be 1..4, got {self.supersample}")
        if not (np.isfinite(self.antialias) and 0 <= self.antialias <= MAX_ANTIALIAS_PX):
            raise UsageError(
                f"fit antialias must be 0..{MAX_ANTIALIAS_PX:g} px, got {self.antialias}"
            )
        if not (np.isfinite(self.footprint) and self.footprint >= 0):
            raise UsageError(f"fit footprint weight must be >= 0, got {self.footprint}")


@dataclass
class FitView:
    """One target of the fit: an image and the camera it is seen from.

    Attributes:
        image: [H, W, 3] target in [0, 1].
        camera: its camera, at the image's size.
    """

    image: np.ndarray
    camera: Camera


@dataclass
class FitResult:
    """The fitted set and how the fit went.

    Attributes:
        gaussians: the set at the iterate kept.
        render: [H, W, 3] its source-view render.
        initial_render: [H, W, 3] the source-view render of the set as given.
        psnr_by_iteration: source-view PSNR of each iterate rendered at the source view,
            the set as given first and the last iterate last.
        iterations_evaluated: the iterate each entry of ``psnr_by_iteration`` belongs to.
        iteration_kept: the iterate kept (0: the set as given).
        views: how many views the fit used, the source view included.
        antialias_px: the widening of the set returned (0: none).
        antialias_dropped: a widening was asked for but not kept: the widened set's fit
            ended below the set as given at the source view, so the set as given was fitted.
        unseen_shrunk: how many Gaussians no fit view shows were scaled by
            ``UNSEEN_SHRINK`` after the fit (module doc).
    """

    gaussians: GaussianSet
    render: np.ndarray
    initial_render: np.ndarray
    psnr_by_iteration: list[float]
    iterations_evaluated: list[int]
    iteration_kept: int
    views: int
    antialias_px: float = 0.0
    antialias_dropped: bool = False
    unseen_shrunk: int = 0


def nearby_cameras(camera: Camera, depth: float, n: int, baseline: float) -> list[Camera]:
    """``n`` cameras moved ``baseline * depth`` beside ``camera``, looking the same way.

    Args:
        camera: the source camera.
        depth: the scene's typical depth in that camera (world units).
        n: how many (0..6): right, left, down, up, back, forward in that order.
        baseline: the move as a share of ``depth``.
    """
    out = []
    for d in _NEARBY_DIRECTIONS[:n]:
        w2c = np.array(camera.world_to_camera, dtype=np.float64)
        # Moving the camera by +d (camera frame) moves every point by -d in its frame.
        w2c[:3, 3] -= baseline * depth * np.asarray(d, np.float64)
        out.append(replace(camera, world_to_camera=w2c))
    return out


def median_depth(gs: GaussianSet, camera: Camera) -> float:
    """The median depth of ``gs``'s centres in front of ``camera`` (1.0 when none are)."""
    z = camera.to_camera_frame(gs.means)[:, 2]
    z = z[z > 1e-6]
    return float(np.median(z)) if z.size else 1.0


def fit_views(
    dense: GaussianSet | None,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions,
    eps2d: float = DEFAULT_EPS2D,
) -> list[FitView]:
    """The fit's targets: the source image, then the dense set's renders beside it.

    Args:
        dense: the set the reduction started from (None: the source view only).
        image: [H, W, 3] source image in [0, 1].
        camera: the source camera at the image's size.
        options: how many nearby views and how far.
        eps2d: rasterizer dilation.
    """
    views = [FitView(np.ascontiguousarray(image, dtype=np.float32), camera)]
    if dense is None or options.nearby_views == 0 or options.iterations == 0:
        return views
    depth = median_depth(dense, camera)
    supersample = options.supersample or (2 if eps2d == 0 else 1)
    for cam in nearby_cameras(camera, depth, options.nearby_views, options.baseline):
        with span("fit.dense_targets"):
            views.append(FitView(dense_target(dense, cam, eps2d, supersample), cam))
    return views


def dense_target(
    dense: GaussianSet, camera: Camera, eps2d: float, supersample: int = 1
) -> np.ndarray:
    """The dense set's render at ``camera``, each pixel the mean of ``supersample`` x
    ``supersample`` samples, clipped to [0, 1]: [H, W, 3] float32.

    A photograph integrates light over each pixel; one sample per pixel aliases the many
    sub-pixel Gaussians of a dense set rendered without dilation (SHARP-layout files, eps2d 0),
    and a reduced set fitted to that aliasing inherits it at novel views.
    """
    from phgs_cli.raster.numpy_api import render_image

    s = supersample
    h, w = camera.height, camera.width
    fine = camera if s == 1 else camera.scaled_to(w * s, h * s)
    img = render_image(dense, fine, eps2d)
    if s > 1:
        img = img.reshape(h, s, w, s, 3).mean(axis=(1, 3))
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def footprint_rates(gs: GaussianSet, camera: Camera) -> np.ndarray:
    """How fast each Gaussian's extent in ``camera``'s image grows with each of its scales.

    The extent of Gaussian ``i`` is ``sum_a k_ia s_ia`` source-view pixels: axis ``a`` seen
    across the ray through the mean, ``k_ia = fx / z_i * sin(angle(axis_a, ray_i))``. An axis
    along the ray adds nothing to the image, one across it ``fx / z`` pixels per unit of scale.

    Args:
        gs: the set; its means and rotations fix the rates (the fit leaves both alone).
        camera: the source camera.

    Returns:
        [N, 3] float64 rates, 0 for Gaussians at or behind the near plane (culled there).
    """
    pc = camera.to_camera_frame(gs.means)  # [N, 3]
    z = pc[:, 2]
    ray = pc / np.maximum(np.linalg.norm(pc, axis=1, keepdims=True), 1e-12)
    w2c = np.asarray(camera.world_to_camera, dtype=np.float64)
    axes = np.einsum("ij,njk->nik", w2c[:3, :3], quat_to_rotmat(gs.quats))  # columns: axes
    cos = np.einsum("ni,nik->nk", ray, axes)
    visible = z > NEAR
    k = np.zeros((len(gs), 3))
    k[visible] = np.sqrt(np.maximum(1.0 - cos[visible] ** 2, 0.0)) * (camera.fx / z[visible, None])
    return k


def _footprint_coefficients(gs, views, options) -> np.ndarray | None:
    """[N, 3] float32 ``footprint * k / samples`` (the term is their dot with the scales), or
    None where the term is off or the scales are not fitted."""
    if options.footprint == 0 or "log_scales" not in dict(options.rates):
        return None
    c = footprint_rates(gs, views[0].camera) * (options.footprint / views[0].image.size)
    return c.astype(np.float32)


def view_schedule(iterations: int, n_views: int) -> list[int]:
    """Which view each of the ``iterations + 1`` renders uses: in turn, the last one at the
    source view (index 0) so the final iterate is always judged."""
    return [it % n_views for it in range(iterations)] + [0]


def fit_source_view(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions | None = None,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
    dense: GaussianSet | None = None,
    backend: str = "numpy",
) -> FitResult:
    """Fit colour, opacity and scales of ``gs`` to its source image (and ``dense`` beside it).

    Args:
        gs: the reduced set.
        image: [H, W, 3] the source image in [0, 1], seen by ``camera`` (at its size).
        camera: the source camera.
        options: iterations, rates and nearby views.
        eps2d: rasterizer dilation.
        on_step: called with the iteration number after each step.
        dense: the set ``gs`` was reduced from, rendered at the nearby views as their
            targets (None: the source view alone).
        backend: ``numpy`` (the kernels and a numpy Adam) or ``torch`` (autograd and
            ``torch.optim.Adam``: the reference, slower).
    """
    if backend not in ("numpy", "torch"):
        raise UsageError(f"fit backend must be numpy or torch, got {backend!r}")
    options = options or FitOptions()
    views = fit_views(dense, image, camera, options, eps2d)
    run = _fit_numpy if backend == "numpy" else _fit_torch
    width = options.antialias
    if width == 0:
        return _shrink_unseen(run(gs, views, options, eps2d, on_step), views, options, eps2d)
    # The widened set is where the fit starts and what it may fall back to (iterate 0): the
    # widening trades some source-view PSNR for novel views by design. What is written is
    # never below the set as given at the source view, though: where the fit cannot win the
    # widening's cost back (SHARP-layout files at r = 0.75 ended 2.4-4.6 dB below the merged
    # set there), the set as given is fitted instead.
    with span("fit.widen"):
        widened = widen_footprints(gs, camera, width)
    fitted = run(widened, views, options, eps2d, on_step)
    from phgs_cli.raster.numpy_api import render_image

    with span("fit.unwidened_render"):
        plain = render_image(gs, views[0].camera, eps2d).astype(np.float32)
    if kept_psnr(fitted) < psnr_of_mse(_mse(plain, views[0].image)):
        unwidened = run(gs, views, options, eps2d, on_step)
        result = replace(unwidened, antialias_px=0.0, antialias_dropped=True)
    else:
        result = replace(fitted, initial_render=plain, antialias_px=width)
    return _shrink_unseen(result, views, options, eps2d)


def _shrink_unseen(result: FitResult, views, options: FitOptions, eps2d: float) -> FitResult:
    """``result`` with the Gaussians no fit view shows scaled by ``UNSEEN_SHRINK``: the
    footprint term's pull where nothing opposes it (module doc; none without the term)."""
    if options.footprint == 0 or options.iterations == 0 or len(result.gaussians) == 0:
        return result
    from phgs_cli.raster.visibility import unseen_in

    gs = result.gaussians
    with span("fit.unseen"):
        unseen = unseen_in(gs, [v.camera for v in views], eps2d)
    if not unseen.any():
        return result
    log_scales = gs.log_scales.copy()
    log_scales[unseen] += np.float32(np.log(UNSEEN_SHRINK))
    return replace(
        result, gaussians=replace(gs, log_scales=log_scales), unseen_shrunk=int(unseen.sum())
    )


def kept_psnr(result: FitResult) -> float:
    """Source-view PSNR of the iterate ``result`` kept."""
    return result.psnr_by_iteration[result.iterations_evaluated.index(result.iteration_kept)]


def _fit_numpy(gs, views, options, eps2d, on_step) -> FitResult:
    from phgs_cli.raster.numpy_api import (
        Settings,
        backward_numpy,
        forward_numpy,
        gaussian_arrays,
    )

    params = gaussian_arrays(gs)  # means, quats, log_scales, opacity_logits, sh
    params[2], params[3] = params[2].copy(), params[3].copy()  # may share gs's memory
    settings = [Settings.make(v.camera, gs.sh_degree, eps2d, NEAR, FAR) for v in views]
    rates = dict(options.rates)
    adam = {k: _Adam(_view(params, k), r) for k, r in rates.items()}
    track = _Best()
    zeros = [np.zeros(v.image.shape[:2], np.float32) for v in views]
    coef = _footprint_coefficients(gs, views, options)
    for it, j in enumerate(view_schedule(options.iterations, len(views))):
        with span(f"fit.forward.view{j}"):
            fwd = forward_numpy(*params, settings[j])
        img = fwd["color"]
        if j == 0:
            finite = all(np.isfinite(_view(params, k)).all() for k in rates)
            track.see(it, img, views[0].image, finite, lambda: {k: _view(params, k) for k in rates})
        if it == options.iterations:
            break
        diff = img - views[j].image
        v_color = (2.0 / diff.size) * diff  # d mean((img - target)^2) / d img
        with span(f"fit.backward.view{j}"):
            grads = backward_numpy(params, fwd, v_color, zeros[j], zeros[j], settings[j])
        with span("fit.adam"):
            if coef is not None:  # d (coef . exp(log_s)) / d log_s
                with np.errstate(over="ignore"):  # an infinite pull is capped in _Adam
                    grads[2] = grads[2] + coef * np.exp(params[2])
            for k, opt in adam.items():
                opt.step(_view(params, k), _view(grads, k))
        if on_step is not None:
            on_step(it + 1)
    return track.result(gs, len(views))


def _fit_torch(gs, views, options, eps2d, on_step) -> FitResult:
    import torch

    from phgs_cli.refine.refine import make_renderer, refinable_tensors

    p, sh_rest = refinable_tensors(gs)
    renders = [make_renderer(v.camera, sh_rest, eps2d) for v in views]
    targets = [torch.from_numpy(v.image) for v in views]
    rates = dict(options.rates)
    fitted = {k: p[k].clone().requires_grad_(True) for k in rates}
    opt = torch.optim.Adam([{"params": [fitted[k]], "lr": r} for k, r in rates.items()])
    coef = _footprint_coefficients(gs, views, options)
    coef = None if coef is None else torch.from_numpy(coef)
    track = _Best()
    for it, j in enumerate(view_schedule(options.iterations, len(views))):
        img = renders[j]({**p, **fitted})
        if j == 0:
            finite = all(bool(torch.isfinite(v).all()) for v in fitted.values())
            track.see(
                it, img.detach().numpy(), views[0].image, finite,
                lambda: {k: v.detach().numpy() for k, v in fitted.items()},
            )  # fmt: skip
        if it == options.iterations:
            break
        opt.zero_grad(set_to_none=True)
        loss = torch.mean((img - targets[j]) ** 2)
        if coef is not None:
            loss = loss + (coef * torch.exp(fitted["log_scales"])).sum()
        loss.backward()
        opt.step()
        if on_step is not None:
            on_step(it + 1)
    return track.result(gs, len(views))


def _mse(img: np.ndarray, target: np.ndarray) -> float:
    """Mean squared error of a render (clipped to [0, 1]) against its target."""
    return float(np.mean(np.square(np.clip(img, 0.0, 1.0) - target, dtype=np.float64)))


class _Best:
    """The source-view iterates seen so far and the best of them."""

    def __init__(self):
        self.err, self.params, self.render, self.first, self.kept = (
            float("inf"),
            None,
            None,
            None,
            0,
        )
        self.history: list[float] = []
        self.evaluated: list[int] = []

    def see(self, it: int, img: np.ndarray, target: np.ndarray, finite: bool, params) -> None:
        """Record iterate ``it`` rendered at the source view (``params`` copied if best)."""
        e = _mse(img, target)
        self.history.append(psnr_of_mse(e))
        self.evaluated.append(it)
        if self.first is None:
            self.first = np.array(img)
        if finite and e < self.err:
            self.err, self.render, self.kept = e, np.array(img), it
            self.params = {k: np.array(v) for k, v in params().items()}

    def result(self, gs: GaussianSet, n_views: int) -> FitResult:
        """The FitResult: ``gs`` itself unless an iterate after the first was best."""
        if self.params is None or self.kept == 0:  # iterate 0 was best, or none was finite
            return FitResult(gs, self.first, self.first, self.history, self.evaluated, 0, n_views)

        def back(name):
            return np.asarray(self.params[name]).astype(getattr(gs, name).dtype, copy=False)

        out = replace(gs, **{k: back(k) for k in self.params})
        return FitResult(
            out, self.render, self.first, self.history, self.evaluated, self.kept, n_views
        )


def _view(arrays: list[np.ndarray], name: str) -> np.ndarray:
    """The part of ``arrays`` (gaussian_arrays order, or gradients shaped alike) that holds
    ``name``, as a view: SH DC is coefficient 0 of the SH array."""
    if name == "sh_dc":
        return arrays[4][:, 0, :]
    return arrays[{"log_scales": 2, "opacity_logits": 3}[name]]


_MAX_GRAD = np.float32(1e18)  # its square, summed over Adam's averages, stays finite


class _Adam:
    """torch.optim.Adam's update (defaults betas 0.9 / 0.999, eps 1e-8) on one float32 array."""

    def __init__(self, like: np.ndarray, lr: float, betas=(0.9, 0.999), eps=1e-8):
        self.m = np.zeros(like.shape, np.float32)
        self.v = np.zeros(like.shape, np.float32)
        self.lr, self.b1, self.b2, self.eps, self.t = lr, betas[0], betas[1], eps, 0

    def step(self, p: np.ndarray, grad: np.ndarray) -> None:
        """Update ``p`` in place from ``grad`` (same shape, any float dtype)."""
        self.t += 1
        # A huge Gaussian's footprint gradient squares past float32 in ``v``: Adam's step
        # depends on g / sqrt(v), not on g's size, so capping g changes nothing but that.
        g = np.clip(grad.astype(np.float32, copy=False), -_MAX_GRAD, _MAX_GRAD)
        self.m *= self.b1
        self.m += (1.0 - self.b1) * g
        self.v *= self.b2
        self.v += (1.0 - self.b2) * (g * g)
        c1 = 1.0 - self.b1**self.t
        c2 = 1.0 - self.b2**self.t
        denom = np.sqrt(self.v) / np.float32(np.sqrt(c2)) + np.float32(self.eps)
        p -= np.float32(self.lr / c1) * (self.m / denom)
