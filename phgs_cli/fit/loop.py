"""The fit itself: the drivers for one and several source views, the footprint term, and
the numpy and torch loops (:mod:`phgs_cli.fit`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.evaluate.metrics import psnr_of_mse
from phgs_cli.fit.antialias import antialias_width, widen_footprints
from phgs_cli.fit.options import UNSEEN_SHRINK, FitOptions, FitResult, FitView, with_iterations
from phgs_cli.fit.views import fit_views_and_source, view_schedule
from phgs_cli.gaussians import GaussianSet, quat_to_rotmat
from phgs_cli.io.camera import Camera
from phgs_cli.profiling import span
from phgs_cli.raster import DEFAULT_EPS2D, FAR, NEAR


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
    # columns: axes; einsum's own loop over this product is several times slower than BLAS
    axes = np.einsum("ij,njk->nik", w2c[:3, :3], quat_to_rotmat(gs.quats), optimize=True)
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


def _loop_of(backend: str):
    """The step loop of ``backend``: ``numpy`` (the kernels) or ``torch`` (the reference)."""
    if backend not in ("numpy", "torch"):
        raise UsageError(f"fit backend must be numpy or torch, got {backend!r}")
    return _fit_numpy if backend == "numpy" else _fit_torch


def fit_source_view(
    gs: GaussianSet,
    image: np.ndarray,
    camera: Camera,
    options: FitOptions | None = None,
    eps2d: float = DEFAULT_EPS2D,
    on_step: Callable[[int], None] | None = None,
    dense: GaussianSet | None = None,
    backend: str = "numpy",
    dense_source: bool = False,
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
        dense_source: ``image`` is the dense set's render at ``camera`` (one sample a
            pixel): the result's ``dense_render`` is not made again.
    """
    run = _loop_of(backend)
    n_dense = None if dense is None else len(dense)
    options = with_iterations(options or FitOptions(), len(gs), n_dense, eps2d)
    views, dense_render = fit_views_and_source(dense, image, camera, options, eps2d,
                                               source=not dense_source)  # fmt: skip
    width = antialias_width(options.antialias, len(gs), n_dense, eps2d)
    # Visibility is judged at the source view's size: at a smaller view a Gaussian smaller
    # than its pixels can cover no pixel centre although a render at full size shows it.
    seen_from = [v.camera.scaled_to(camera.width, camera.height) for v in views]
    nearby = (views[1].camera.width, views[1].camera.height) if len(views) > 1 else None
    if width == 0:
        result = replace(run(gs, views, options, eps2d, on_step), nearby_size=nearby,
                         dense_render=dense_render)  # fmt: skip
        return _shrink_unseen(result, seen_from, options, eps2d)
    # The widened set is where the fit starts and what it may fall back to (iterate 0): the
    # widening trades some source-view PSNR for novel views by design. What is written is
    # never below the set as given at the source view, though: where the fit cannot win the
    # widening's cost back (SHARP-layout files at high keep ratios, docs/how-it-works.md),
    # the set as given is fitted instead.
    with span("fit.widen"):
        widened = widen_footprints(gs, camera, width)
    from phgs_cli.raster.numpy_api import render_image

    with span("fit.unwidened_render"):
        plain = render_image(gs, views[0].camera, eps2d).astype(np.float32)
    floor = psnr_of_mse(_mse(plain, views[0].image))
    # The widened fit stops once it cannot reach the set as given (_Best.cannot_reach).
    fitted = run(widened, views, options, eps2d, on_step, floor=floor)
    if kept_psnr(fitted) < floor:
        unwidened = run(gs, views, options, eps2d, on_step)
        result = replace(unwidened, antialias_px=0.0, antialias_dropped=True,
                         antialias_tried=width)  # fmt: skip
    else:
        result = replace(fitted, initial_render=plain, antialias_px=width, antialias_tried=width)
    result = replace(result, nearby_size=nearby, dense_render=dense_render)
    return _shrink_unseen(result, seen_from, options, eps2d)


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
    error over the source views (:mod:`phgs_cli.fit`).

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
                               on_step, dense, backend, sources[0].dense_render)  # fmt: skip
    loop = _loop_of(backend)
    # The steps by keep ratio were measured on one source view and the views beside it;
    # several source views take their own (benchmarks/results/peers_fit_rates15.md).
    options = with_iterations(options or FitOptions(), len(gs), None, eps2d, several=True)
    views = [FitView(np.ascontiguousarray(v.image, dtype=np.float32), v.camera) for v in sources]
    k = len(views)

    def run(start):
        return loop(start, views, options, eps2d, on_step, n_sources=k)

    # No widening: it stands in for the novel views one source view cannot show, and
    # several source views show them; widened in one view's pixels, the set blurs the others.
    result = run(gs)
    # The loop rendered every view at the set as given (its first round) and the first view
    # at the iterate it kept.
    plain = result.initial_render
    given = result.given_errors or [_mse(plain, views[0].image),
                                    *_source_errors(gs, views[1:], eps2d)]  # fmt: skip
    cameras = [v.camera for v in views]
    # The fitted set's renders at the other views also say which Gaussians no view shows.
    from phgs_cli.raster.visibility import renders_and_unseen

    with span("fit.judge"):
        renders, unseen = renders_and_unseen(result.gaussians, cameras, eps2d)
        errors = [_mse(result.render, views[0].image),
                  *(_mse(r.astype(np.float64), v.image) for r, v in zip(renders[1:], views[1:],
                                                                        strict=True))]  # fmt: skip
    if np.mean(errors) < np.mean(given):
        result = replace(result, initial_render=plain)
    else:  # NaN included: the fit never writes a set worse than the unfitted one
        result = replace(result, gaussians=gs, render=plain, initial_render=plain,
                         iteration_kept=0, antialias_px=0.0)  # fmt: skip
        errors, unseen = given, None
    pairs = [(psnr_of_mse(a), psnr_of_mse(b)) for a, b in zip(given, errors, strict=True)]
    return _shrink_unseen(replace(result, source_psnr=pairs), cameras, options, eps2d, unseen)


def _source_errors(gs: GaussianSet, views: list[FitView], eps2d: float) -> list[float]:
    """The mean squared error of ``gs`` at each view against its target."""
    from phgs_cli.raster.numpy_api import render_colors

    with span("fit.judge"):  # render_image's float64 values, the set's arrays gathered once
        renders = render_colors(gs, [v.camera for v in views], eps2d)
        return [_mse(r.astype(np.float64), v.image) for r, v in zip(renders, views, strict=True)]


def _shrink_unseen(
    result: FitResult, cameras, options: FitOptions, eps2d: float, unseen=None
) -> FitResult:
    """``result`` with the Gaussians no camera shows scaled by ``UNSEEN_SHRINK``: the
    footprint term's pull where nothing opposes it (none without the term; :mod:`phgs_cli.fit`).
    ``unseen``: the [N] mask of ``result``'s set at ``cameras`` where already known."""
    if options.footprint == 0 or options.iterations == 0 or len(result.gaussians) == 0:
        return result
    from phgs_cli.raster.visibility import unseen_in

    gs = result.gaussians
    if unseen is None:
        with span("fit.unseen"):
            unseen = unseen_in(gs, cameras, eps2d)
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


def _fit_numpy(gs, views, options, eps2d, on_step, n_sources=1, floor=None) -> FitResult:
    from phgs_cli.raster.fixed import bin_view
    from phgs_cli.raster.numpy_api import (
        Settings,
        backward_fixed,
        fixed_view,
        forward_binned,
        forward_fixed,
        gaussian_arrays,
        shared_depth_order,
    )
    from phgs_cli.raster.scratch import Scratch

    means, quats, log_scales, logits, sh = gaussian_arrays(gs)
    # The fitted arrays may share gs's memory; the fit updates them in place.
    params = {"log_scales": log_scales.copy(), "opacity_logits": logits.copy(),
              "sh_dc": sh[:, 0, :].copy()}  # fmt: skip
    settings = [Settings.make(v.camera, gs.sh_degree, eps2d, NEAR, FAR) for v in views]
    # Means, rotations and the SH beyond DC stay fixed: each visit computes the view's share
    # of the projection that depends only on them into one table the visits refill, but
    # not its depth order, sorted once per view (once for all the views beside a source,
    # which share it). A table the size of the set kept for every view costs more peak
    # memory than the recomputing costs time (benchmarks/results/fit_fixed_tables.md).
    depth = shared_depth_order(means)
    fv = None
    # Each view's tile lists, kept while the fitted extents grow within their room.
    bins = [None] * len(views)
    # The steps' large arrays, written in place from one step to the next.
    scratch = Scratch()
    rates = dict(options.rates)
    adam = {k: _Adam(params[k], r) for k, r in rates.items()}
    track = _Best(keep_last=n_sources > 1)
    coef = _footprint_coefficients(gs, views, options, n_sources)
    fitted = (params["log_scales"], params["opacity_logits"], params["sh_dc"])

    def render(j):
        nonlocal fv
        s = settings[j]
        fv = fixed_view(means, quats, sh, s, depth(s), into=fv)
        with span(f"fit.forward.view{j}"):
            fwd = None if bins[j] is None else forward_binned(fv, bins[j], *fitted, s.width,
                                                              s.height, scratch)  # fmt: skip
            if fwd is None:
                with span("raster.bin"):
                    bins[j] = bin_view(fv, *fitted, s.width, s.height, scratch)
                fwd = forward_binned(fv, bins[j], *fitted, s.width, s.height, scratch)
                fwd = fwd or forward_fixed(fv, *fitted, s.width, s.height)
        return fwd

    def gradients(j, fwd, copy=False):
        s = settings[j]
        diff = fwd["color"] - views[j].image
        v_color = (2.0 / diff.size) * diff  # d mean((img - target)^2) / d img
        with span(f"fit.backward.view{j}"):
            g = backward_fixed(fv, *fitted, fwd, v_color, s.width, s.height, scratch)
        # The scratch buffers hold the next view's gradients: a gradient kept for a later
        # step is copied.
        return dict(zip(("log_scales", "opacity_logits", "sh_dc"),
                        (np.array(a) for a in g) if copy else g, strict=True))  # fmt: skip

    first_round = _first_round(n_sources, options.iterations, len(views))
    early, given = {}, []
    for it, j in enumerate(view_schedule(options.iterations, len(views))):
        if j in early:
            grads = early.pop(j)
        else:
            fwd = render(j)
            img = fwd["color"]
            if j == 0:
                finite = all(np.isfinite(params[k]).all() for k in rates)
                track.see(it, img, views[0].image, finite, lambda: {k: params[k] for k in rates})
                if track.cannot_reach(floor, options.iterations, it):
                    break
            if it == options.iterations:
                break
            start = first_round and it == 0
            grads = gradients(j, fwd, copy=start)
            if start:
                given.append(_mse(img, views[0].image))
                for v in range(1, len(views)):
                    fwd = render(v)
                    given.append(_mse(fwd["color"], views[v].image))
                    early[v] = gradients(v, fwd, copy=True)
        with span("fit.adam"):
            if coef is not None:  # d (coef . exp(log_s)) / d log_s
                with np.errstate(over="ignore"):  # an infinite pull is capped in the step
                    grads["log_scales"] += coef * np.exp(params["log_scales"])
            grew = {k: opt.step(params[k], grads[k]) for k, opt in adam.items()}
        for v, b in enumerate(bins):
            if b is not None and not b.grew(grew.get("log_scales", 0.0),
                                            grew.get("opacity_logits", 0.0)):  # fmt: skip
                bins[v] = None
        if on_step is not None:
            on_step(it + 1)
    return replace(track.result(gs, len(views)), steps=options.iterations, rates=options.rates,
                   given_errors=given)  # fmt: skip


def _fit_torch(gs, views, options, eps2d, on_step, n_sources=1, floor=None) -> FitResult:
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
    first_round = _first_round(n_sources, options.iterations, len(views))
    early, given = {}, []
    keys = list(rates)

    def image_loss(j, img):
        return torch.mean((img - targets[j]) ** 2)

    def footprint_loss():
        return (coef * torch.exp(fitted["log_scales"])).sum()

    for it, j in enumerate(view_schedule(options.iterations, len(views))):
        opt.zero_grad(set_to_none=True)
        if j in early:
            if coef is not None:
                footprint_loss().backward()
            for k, g in zip(keys, early.pop(j), strict=True):
                fitted[k].grad = g if fitted[k].grad is None else fitted[k].grad + g
            opt.step()
            if on_step is not None:
                on_step(it + 1)
            continue
        img = renders[j]({**p, **fitted})
        if j == 0:
            finite = all(bool(torch.isfinite(v).all()) for v in fitted.values())
            track.see(
                it, img.detach().numpy(), views[0].image, finite,
                lambda: {k: v.detach().numpy() for k, v in fitted.items()},
            )  # fmt: skip
            if track.cannot_reach(floor, options.iterations, it):
                break
        if it == options.iterations:
            break
        if first_round and it == 0:
            given.append(_mse(img.detach().numpy(), views[0].image))
            for v in range(1, len(views)):
                other = renders[v]({**p, **fitted})
                given.append(_mse(other.detach().numpy(), views[v].image))
                loss_v = image_loss(v, other)
                early[v] = torch.autograd.grad(loss_v, [fitted[k] for k in keys])
        loss = image_loss(j, img)
        if coef is not None:
            loss = loss + footprint_loss()
        loss.backward()
        opt.step()
        if on_step is not None:
            on_step(it + 1)
    return replace(track.result(gs, len(views)), steps=options.iterations, rates=options.rates,
                   given_errors=given)  # fmt: skip


def _first_round(n_sources: int, iterations: int, n_views: int) -> bool:
    """Whether the loop's first round takes every view's gradient at the set as given: with
    several source views and a round of steps to take, so that round's renders are also the
    unfitted set's errors the judge needs (:func:`fit_source_views`)."""
    return n_sources > 1 and iterations >= n_views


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

    def cannot_reach(self, floor: float | None, iterations: int, it: int) -> bool:
        """Whether the iterates left cannot bring the source view up to ``floor`` dB.

        The source-view PSNR of a fit rises by less at each evaluation than at the one
        before (its gains shrink as Adam converges: benchmarks/results/fit_early_stop.md).
        Then no iterate after ``it`` scores above the best so far plus the last gain for
        every evaluation left; below ``floor`` that bound says the fit will end below it.
        At least three evaluations, the last gain positive and every iterate finite.
        """
        h = self.history
        if floor is None or len(h) < 3 or it >= iterations or not np.isfinite(h).all():
            return False
        gain = h[-1] - h[-2]
        step = self.evaluated[-1] - self.evaluated[-2]
        left = (iterations - it + step - 1) // step  # evaluations still to come
        return gain > 0 and max(h) + gain * left < floor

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

    def step(self, p: np.ndarray, grad: np.ndarray) -> float:
        """Update ``p`` (C-contiguous) in place from ``grad`` (same shape, float64; a
        float64 ``grad`` is overwritten with the steps taken).

        Returns:
            The largest increase of any element (0 when none grew).
        """
        from phgs_cli.fit.adam import adam_range
        from phgs_cli.parallel import for_ranges

        self.t += 1
        c1 = 1.0 - self.b1**self.t
        c2 = 1.0 - self.b2**self.t
        if not p.flags.c_contiguous:
            raise ValueError("Adam updates C-contiguous arrays in place")
        steps = np.ascontiguousarray(grad, np.float64).reshape(-1)  # the kernel's steps
        for_ranges(
            adam_range, p.size, p.reshape(-1), steps, self.m, self.v, self.lr / c1, self.b1,
            self.b2, self.eps, np.sqrt(c2),
        )  # fmt: skip
        return max(0.0, -float(steps.min())) if steps.size else 0.0
