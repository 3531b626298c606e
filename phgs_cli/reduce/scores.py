"""Per-Gaussian importance scores and the selectors that turn them into a kept set.

A score maps a :class:`ScoreContext` to [N] non-negative weights; the kept set is then drawn
by weighted sampling without replacement (:func:`phgs_cli.reduce.sampling.weighted_sample`). Every
criterion registers with :func:`register_score` (a score) or :func:`register_selector` (a rule
that picks the kept set itself, like RM); render-based scores load the rasterizer's kernels
only when they run, so listing the choices stays cheap.

Edge normalisation: ``E = |Laplacian(gray)| / max |Laplacian(gray)|`` over the image (its
minimum is 0 on any image with a flat patch, so this is min-max). Dividing by the maximum
makes ``E`` independent of the image's bit depth and contrast, and keeps the paper's
weights meaningful: the strongest edge counts twice as much as a fully opaque Gaussian.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera
from phgs_cli.io.image import grayscale
from phgs_cli.reduce.pixels import SourcePixels, source_pixels
from phgs_cli.reduce.sampling import stratified_uniform_sample, weighted_sample

LAMBDA_EDGE = 2.0
LAMBDA_OPACITY = 1.0


@dataclass
class ScoreContext:
    """What a score may look at. Per-pixel maps are computed once and cached."""

    gaussians: GaussianSet
    camera: Camera  # already scaled to the image's size
    image: np.ndarray  # [H, W, 3] float RGB in [0, 1]
    _pixels: SourcePixels | None = None
    _cache: dict = field(default_factory=dict)

    @property
    def pixels(self) -> SourcePixels:
        if self._pixels is None:
            self._pixels = source_pixels(self.gaussians.means, self.camera)
        return self._pixels

    def gather(self, pixel_map: np.ndarray) -> np.ndarray:
        """[H, W] map -> [N] value at each Gaussian's source pixel (0 outside the image)."""
        px = self.pixels
        out = pixel_map.reshape(-1)[px.flat_index].astype(np.float64, copy=False)
        out[~px.inside] = 0.0
        return out


ScoreFn = Callable[[ScoreContext], np.ndarray]
SelectFn = Callable[[ScoreContext, int, int], np.ndarray]  # (ctx, m, seed) -> kept indices
SCORES: dict[str, ScoreFn] = {}
SELECTORS: dict[str, SelectFn] = {}
DESCRIPTIONS: dict[str, str] = {}


def register_score(name: str, description: str):
    """Decorator: make ``fn(ctx) -> [N] weights`` available as ``--score name``."""

    def deco(fn: ScoreFn) -> ScoreFn:
        SCORES[name] = fn
        DESCRIPTIONS[name] = description
        return fn

    return deco


def register_selector(name: str, description: str):
    """Decorator: make ``fn(ctx, m, seed) -> [m] sorted indices`` available as ``--score name``."""

    def deco(fn: SelectFn) -> SelectFn:
        SELECTORS[name] = fn
        DESCRIPTIONS[name] = description
        return fn

    return deco


def laplacian_edges(image: np.ndarray) -> np.ndarray:
    """[H, W, 3] RGB -> [H, W] absolute 4-neighbour Laplacian of the grey image, in [0, 1].

    Borders replicate the edge pixel (no response from outside the image).
    """
    g = grayscale(image.astype(np.float64))
    p = np.pad(g, 1, mode="edge")
    lap = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * g
    e = np.abs(lap)
    peak = e.max()
    return e / peak if peak > 0 else e


def local_entropy(image: np.ndarray, radius: int = 4, bins: int = 32) -> np.ndarray:
    """[H, W] Shannon entropy (bits) of grey levels in a (2r+1)^2 window, divided by log2(bins).

    Grey levels are quantised to ``bins`` levels; windows are clipped at the border.
    """
    g = grayscale(image.astype(np.float64))
    q = np.minimum((g * bins).astype(np.int64), bins - 1)
    h, w = g.shape
    ent = np.zeros((h, w))
    total = _box_sum(np.ones((h, w)), radius)
    for b in range(bins):
        cnt = _box_sum((q == b).astype(np.float64), radius)
        p = cnt / total
        with np.errstate(divide="ignore", invalid="ignore"):
            ent -= np.where(p > 0, p * np.log2(p), 0.0)
    return ent / np.log2(bins)


def _box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """Sum over the clipped (2r+1)^2 window around each pixel, via an integral image."""
    h, w = a.shape
    s = np.zeros((h + 1, w + 1))
    s[1:, 1:] = a.cumsum(0).cumsum(1)
    y0 = np.clip(np.arange(h) - r, 0, h)
    y1 = np.clip(np.arange(h) + r + 1, 0, h)
    x0 = np.clip(np.arange(w) - r, 0, w)
    x1 = np.clip(np.arange(w) + r + 1, 0, w)
    return s[y1][:, x1] - s[y0][:, x1] - s[y1][:, x0] + s[y0][:, x0]


@register_score("im", "the paper's importance: 2 * Laplacian edge + 1 * opacity")
def im_score(ctx: ScoreContext) -> np.ndarray:
    # In place (same values as the plain expression): [N] float64 temporaries add up at
    # SHARP size.
    s = edge_score(ctx)
    s *= LAMBDA_EDGE
    o = opacity_score(ctx)
    o *= LAMBDA_OPACITY
    s += o
    return s


@register_score("opacity", "opacity after the sigmoid")
def opacity_score(ctx: ScoreContext) -> np.ndarray:
    # sigmoid(x) = 1 / (1 + exp(-x)), in one float64 buffer.
    y = np.negative(ctx.gaussians.opacity_logits, dtype=np.float64)
    with np.errstate(over="ignore"):
        np.exp(y, out=y)
    y += 1.0
    return np.reciprocal(y, out=y)


@register_score("edge", "Laplacian edge response at the source pixel")
def edge_score(ctx: ScoreContext) -> np.ndarray:
    if "edges" not in ctx._cache:
        ctx._cache["edges"] = laplacian_edges(ctx.image)
    return ctx.gather(ctx._cache["edges"])


@register_score("entropy", "local Shannon entropy of the image (SparseSplat-style)")
def entropy_score(ctx: ScoreContext) -> np.ndarray:
    return ctx.gather(local_entropy(ctx.image))


# RM, the paper's baseline, is a selector: in each layer it keeps as many Gaussians as IM keeps
# there, chosen uniformly, so it isolates *which* Gaussians IM picks.
@register_selector("random", "RM: uniform within each layer, as many per layer as IM keeps")
def random_selector(ctx: ScoreContext, m: int, seed: int) -> np.ndarray:
    kept_im = select("im", ctx, m, seed)
    layers = ctx.pixels.layer
    labels, counts = np.unique(layers[kept_im], return_counts=True)
    return stratified_uniform_sample(
        layers, dict(zip(labels.tolist(), counts.tolist(), strict=True)), seed + 1
    )


def _render_score(name: str) -> ScoreFn:
    """The score ``phgs_cli.reduce.render_scores.<name>_score(gs, camera)`` as a ScoreFn."""

    def score(ctx: ScoreContext) -> np.ndarray:
        from phgs_cli.reduce import render_scores  # noqa: PLC0415 - the kernels

        fn = getattr(render_scores, f"{name}_score")
        w = np.asarray(fn(ctx.gaussians, ctx.camera), dtype=np.float64)
        return w if not w.size or w.min() >= 0 else rank_weights(w)

    return score


for _name, _description in {
    "contribution": "sum of blending weights at the source view",
    "lightgaussian": "LightGaussian global significance at the source view",
    "pup": "PUP 3D-GS Fisher sensitivity at the source view",
}.items():
    register_score(_name, _description)(_render_score(_name))


def score_names() -> list[str]:
    return list(DESCRIPTIONS)


def rank_weights(score: np.ndarray) -> np.ndarray:
    """Weights for a signed score whose ranking is what the method defines (PUP's log-det).

    Each item weighs its rank over N, so sampling favours high scores whatever their scale;
    items at the minimum (PUP's floor: Gaussians that reach no pixel) weigh 0. A plain shift
    by the minimum would not do: the floor (-345) is so far below every visible Gaussian's
    score that all visible weights would come out nearly equal.
    """
    order = np.argsort(score, kind="stable")
    w = np.empty(len(score))
    w[order] = np.arange(1, len(score) + 1) / len(score)
    w[score == score.min()] = 0.0
    return w


def select(name: str, ctx: ScoreContext, m: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of the ``m`` Gaussians kept by criterion ``name``.

    Raises:
        UsageError: unknown criterion.
    """
    if name in SELECTORS:
        return SELECTORS[name](ctx, m, seed)
    if name not in SCORES:
        raise UsageError(f"unknown score {name!r}; choose from {', '.join(score_names())}")
    return weighted_sample(SCORES[name](ctx), m, seed)
