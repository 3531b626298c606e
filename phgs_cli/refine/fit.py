"""Test-time fitting: a few Adam steps on the reduced set at the source view and beside it.

The training-free counterpart of the learned refiner. The rasterizer's backward gives the
gradient of the image error with respect to every kept Gaussian's colour, opacity and scales;
means and rotations stay fixed, since one view cannot tell a move along the ray from a change
of size. The targets are the source image at the source camera and the dense set's own
renders at a few cameras beside it: fitted to one view alone, a reduced set trades the novel
views away for the source. The steps visit the views in turn, so a step costs one render.

The image terms leave a Gaussian's size all but free where it barely changes the picture, and
every pixel of extent is a tile to composite at every view: a small pull on each extent (the
footprint term) makes those Gaussians as small as the image allows, and the ones no fit view
shows at all are scaled by ``UNSEEN_SHRINK`` once the fit ends (their renders stay the same
bit for bit, :mod:`phgs_cli.raster.visibility`). The iterate kept is the one closest to the
source image, the set as given included, so the fit never writes a set that matches it worse
than the reduction it started from.

With several source views (:func:`fit_source_views`) the steps visit the source views in turn
and no views beside them, and the set is not widened: the source views already see the set
from several sides, and each view more is a step that comes round less often. The last
iterate is kept when its mean squared error over every source view (one full round, each view
rendered once at the end) is below the unfitted set's; otherwise the unfitted set is
written. Comparing every iterate by that measure would cost a round of renders per step.

The loop runs on the numpy kernels and a numpy Adam (torch's update rule), so the default
``phgs compact`` never imports torch; ``backend="torch"`` runs the same fit through
``torch.autograd`` and ``torch.optim.Adam``, the reference the tests compare against. The
fit's figures are in docs/how-it-works.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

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
# as this much more squared error on one image sample. The weakest weight tried that leaves
# fewer Gaussian-tile pairs than splat-transform's output with the widening on; heavier ones
# cost target-view PSNR (docs/how-it-works.md).
DEFAULT_FOOTPRINT_WEIGHT = 2e-3
# Scale factor for the Gaussians no fit view shows, under the footprint term (module doc):
# their renders stay the same bit for bit, and smaller ones lie in fewer tiles; of the factors
# tried none changed the target views, and smaller ones saved little more
# (docs/how-it-works.md).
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
        source_psnr: with several source views, the PSNR at each source view of the set as
            given and of the set returned, ``[(given, returned), ...]``; empty with one.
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
    source_psnr: list[tuple[float, float]] = field(default_factory=list)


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


def _footprint_coefficients(gs, views, options, n_sources: int = 1) -> np.ndarray | None:
    """[N, 3] float32 ``footprint * k / samples`` (the term is their dot with the scales), or
    None where the term is off or the scales are not fitted. With several source views, the
    mean over them: each Gaussian's extent counts in every view that shows it."""
    if options.footprint == 0 or "log_scales" not in dict(options.rates):
        return None
    c = sum(
        footprint_rates(gs, v.camera) * (options.footprint / v.image.size)
        for v in views[:n_sources]
    )
    return (c / n_sources).astype(np.float32)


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
    # widening's cost back (SHARP-layout files at high keep ratios, docs/how-it-works.md),
    # the set as given is fitted instead.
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


def fit_source_views(
    gs: GaussianSet,
    sources: list[FitView],
    options: FitOptions | None = None,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
    dense: GaussianSet | None = None,
    backend: str = "numpy",
) -> FitResult:
    """Fit colour, opacity and scales of ``gs`` to one or several source views.

    One source view is :func:`fit_source_view` (its photo or the dense render there, and
    ``dense``'s renders beside it). With several, the steps visit the source views in turn and
    no views beside them, the set is not widened (``options.antialias`` applies to one source
    view), and the last iterate is kept unless the unfitted set has the lower mean squared
    error over the source views (module doc).

    Args:
        gs: the reduced set.
        sources: the source views' targets (a photo, or the dense set's render there), each
            camera at its target's size.
        options, eps2d, on_step, backend: as :func:`fit_source_view`.
        dense: the set ``gs`` was reduced from (the views beside a lone source view).
    """
    if not sources:
        raise UsageError("the fit needs at least one source view")
    if len(sources) == 1:
        return fit_source_view(gs, sources[0].image, sources[0].camera, options, eps2d,
                               on_step, dense, backend)  # fmt: skip
    if backend not in ("numpy", "torch"):
        raise UsageError(f"fit backend must be numpy or torch, got {backend!r}")
    options = options or FitOptions()
    views = [FitView(np.ascontiguousarray(v.image, dtype=np.float32), v.camera) for v in sources]
    k = len(views)

    def run(start):
        fn = _fit_numpy if backend == "numpy" else _fit_torch
        return fn(start, views, options, eps2d, on_step, n_sources=k)

    given, plain = _source_errors(gs, views, eps2d)
    # No widening: it stands in for the novel views one source view cannot show, and
    # several source views show them; widened in one view's pixels, the set blurs the others.
    result = run(gs)
    errors, _ = _source_errors(result.gaussians, views, eps2d)
    if np.mean(errors) < np.mean(given):
        result = replace(result, initial_render=plain)
    else:  # NaN included: the fit never writes a set worse than the unfitted one
        result = replace(result, gaussians=gs, render=plain, initial_render=plain,
                         iteration_kept=0, antialias_px=0.0)  # fmt: skip
        errors = given
    pairs = [(psnr_of_mse(a), psnr_of_mse(b)) for a, b in zip(given, errors, strict=True)]
    return _shrink_unseen(replace(result, source_psnr=pairs), views, options, eps2d)


def _source_errors(gs: GaussianSet, views: list[FitView], eps2d: float):
    """The mean squared error of ``gs`` at each view against its target, and its [H, W, 3]
    float32 render at the first view."""
    from phgs_cli.raster.numpy_api import render_image

    errors, first = [], None
    with span("fit.judge"):
        for v in views:
            img = render_image(gs, v.camera, eps2d).astype(np.float32)
            errors.append(_mse(img, v.image))
            first = img if first is None else first
    return errors, first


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


def _fit_numpy(gs, views, options, eps2d, on_step, n_sources=1) -> FitResult:
    from phgs_cli.raster.numpy_api import (
        Settings,
        backward_fixed,
        fixed_view,
        forward_fixed,
        gaussian_arrays,
    )

    means, quats, log_scales, logits, sh = gaussian_arrays(gs)
    # The fitted arrays may share gs's memory; the fit updates them in place.
    params = {"log_scales": log_scales.copy(), "opacity_logits": logits.copy(),
              "sh_dc": sh[:, 0, :].copy()}  # fmt: skip
    settings = [Settings.make(v.camera, gs.sh_degree, eps2d, NEAR, FAR) for v in views]
    # Means, rotations and the SH beyond DC stay fixed: each view's share of the projection
    # that depends only on them is computed once, at the view's first visit.
    fixed = [None] * len(views)
    rates = dict(options.rates)
    adam = {k: _Adam(params[k], r) for k, r in rates.items()}
    track = _Best(keep_last=n_sources > 1)
    coef = _footprint_coefficients(gs, views, options, n_sources)
    fitted = (params["log_scales"], params["opacity_logits"], params["sh_dc"])
    for it, j in enumerate(view_schedule(options.iterations, len(views))):
        s = settings[j]
        if fixed[j] is None:
            fixed[j] = fixed_view(means, quats, sh, s)
        with span(f"fit.forward.view{j}"):
            fwd = forward_fixed(fixed[j], *fitted, s.width, s.height)
        img = fwd["color"]
        if j == 0:
            finite = all(np.isfinite(params[k]).all() for k in rates)
            track.see(it, img, views[0].image, finite, lambda: {k: params[k] for k in rates})
        if it == options.iterations:
            break
        diff = img - views[j].image
        v_color = (2.0 / diff.size) * diff  # d mean((img - target)^2) / d img
        with span(f"fit.backward.view{j}"):
            g_scales, g_logits, g_dc = backward_fixed(fixed[j], *fitted, fwd, v_color,
                                                      s.width, s.height)  # fmt: skip
        grads = {"log_scales": g_scales, "opacity_logits": g_logits, "sh_dc": g_dc}
        with span("fit.adam"):
            if coef is not None:  # d (coef . exp(log_s)) / d log_s
                with np.errstate(over="ignore"):  # an infinite pull is capped in the step
                    grads["log_scales"] += coef * np.exp(params["log_scales"])
            for k, opt in adam.items():
                opt.step(params[k], grads[k])
        if on_step is not None:
            on_step(it + 1)
    return track.result(gs, len(views))


def _fit_torch(gs, views, options, eps2d, on_step, n_sources=1) -> FitResult:
    import torch

    from phgs_cli.refine.refine import make_renderer, refinable_tensors

    p, sh_rest = refinable_tensors(gs)
    renders = [make_renderer(v.camera, sh_rest, eps2d) for v in views]
    targets = [torch.from_numpy(v.image) for v in views]
    rates = dict(options.rates)
    fitted = {k: p[k].clone().requires_grad_(True) for k in rates}
    opt = torch.optim.Adam([{"params": [fitted[k]], "lr": r} for k, r in rates.items()])
    coef = _footprint_coefficients(gs, views, options, n_sources)
    coef = None if coef is None else torch.from_numpy(coef)
    track = _Best(keep_last=n_sources > 1)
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
    """The source-view iterates seen so far and the best of them (``keep_last``: the last
    finite one, for several source views, judged after the loop)."""

    def __init__(self, keep_last: bool = False):
        self.keep_last = keep_last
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
        if finite and (e < self.err or (self.keep_last and it > 0)):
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


class _Adam:
    """torch.optim.Adam's update (defaults betas 0.9 / 0.999, eps 1e-8) on one float32 array,
    in one compiled pass over its elements instead of numpy's dozen."""

    def __init__(self, like: np.ndarray, lr: float, betas=(0.9, 0.999), eps=1e-8):
        self.m = np.zeros(like.size, np.float32)
        self.v = np.zeros(like.size, np.float32)
        self.lr, self.b1, self.b2, self.eps, self.t = lr, betas[0], betas[1], eps, 0

    def step(self, p: np.ndarray, grad: np.ndarray) -> None:
        """Update ``p`` (C-contiguous) in place from ``grad`` (same shape, float64)."""
        from phgs_cli.parallel import for_ranges
        from phgs_cli.refine.adam import adam_range

        self.t += 1
        c1 = 1.0 - self.b1**self.t
        c2 = 1.0 - self.b2**self.t
        if not p.flags.c_contiguous:
            raise ValueError("Adam updates C-contiguous arrays in place")
        for_ranges(
            adam_range, p.size, p.reshape(-1), np.ascontiguousarray(grad, np.float64).reshape(-1),
            self.m, self.v, self.lr / c1, self.b1, self.b2, self.eps, np.sqrt(c2),
        )  # fmt: skip
