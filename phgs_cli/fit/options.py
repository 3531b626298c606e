"""The fit's options and constants, its targets and its result."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from phgs_cli.errors import UsageError
from phgs_cli.fit.antialias import UNDILATED_MAX_KEEP_RATIO
from phgs_cli.gaussians import GaussianSet
from phgs_cli.io.camera import Camera

# Adam rates per parameter for a few dozen steps (3DGS trains for 30,000 at 0.0025 / 0.05 /
# 0.005; a short fit takes larger steps on the same scale).
DEFAULT_RATES = {"sh_dc": 0.01, "opacity_logits": 0.05, "log_scales": 0.005}
# Directions (camera frame) of the views beside the source: right, left, down, up, back,
# forward. Four sideways views see round every edge the source view sees. Beside a dilated
# file the first two scored level with four at the target views of every set, for half the
# dense renders; a file rendered without dilation (sub-pixel Gaussians) keeps four
# (benchmarks/results/peers_fit_views2.md).
NEARBY_DIRECTIONS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
MAX_NEARBY_VIEWS = len(NEARBY_DIRECTIONS)
DILATED_NEARBY_VIEWS = 2
UNDILATED_NEARBY_VIEWS = 4
MAX_ANTIALIAS_PX = 4.0
# Weight of the footprint term: one source-view pixel more extent on one Gaussian costs as much
# as this much more squared error on one image sample. The weakest weight tried that leaves
# fewer Gaussian-tile pairs than splat-transform's output with the widening on; heavier ones
# cost target-view PSNR (docs/how-it-works.md).
DEFAULT_FOOTPRINT_WEIGHT = 2e-3
# Scale factor for the Gaussians no fit view shows, under the footprint term (:mod:`phgs_cli.fit`):
# their renders stay the same bit for bit, and smaller ones lie in fewer tiles; of the factors
# tried none changed the target views, and smaller ones saved little more
# (docs/how-it-works.md).
UNSEEN_SHRINK = 0.25
# The views beside the source of a file rendered without dilation (2 x 2 samples a pixel)
# are made at this share of the source view's size: 1.5 samples a source-view pixel each
# side, still more than a dilated file's views get (docs/how-it-works.md).
SUPERSAMPLED_NEARBY_SCALE = 0.75
# The fit's default Adam steps and the factor on DEFAULT_RATES they run at, by keep ratio:
# (largest ratio, steps, rate factor) in turn, for a file rendered with dilation and one
# without (eps2d 0). A set kept to more of its dense file starts nearer its targets (fewer
# merges) and ends its fit sooner; each row is the fewest steps measured that kept every
# set's target views within reach of 20 steps at the rates
# (benchmarks/results/peers_fit_steps_by_keep.md, peers_fit_rates15.md). Files without
# dilation keep 20 steps at the rates up to a quarter, where larger rates cost them more, and
# above half take 5: their source view peaks that early, so more steps end on the same
# iterate.
DILATED_FIT_STEPS = ((0.25, 15, 1.5), (0.5, 10, 1.5), (1.0, 7, 1.5))
UNDILATED_FIT_STEPS = ((0.25, 20, 1.0), (UNDILATED_MAX_KEEP_RATIO, 10, 1.5), (1.0, 5, 1.0))
# Several source views of a dilated file (steps, rate factor), and of one without dilation,
# whatever the keep ratio; a lone source view whose dense set is not known takes
# UNKNOWN_RATIO_STEPS.
DILATED_SEVERAL_VIEW_STEPS = (15, 1.5)
UNDILATED_SEVERAL_VIEW_STEPS = UNKNOWN_RATIO_STEPS = (20, 1.0)
DEFAULT_FIT_STEPS = UNKNOWN_RATIO_STEPS[0]


@dataclass(frozen=True)
class FitOptions:
    """How the fit runs.

    Attributes:
        iterations: Adam steps (0: no fit). None: by the keep ratio and the file's
            dilation (:func:`default_steps`: ``DILATED_FIT_STEPS``,
            ``UNDILATED_FIT_STEPS``; with several source views ``DILATED_SEVERAL_VIEW_STEPS``,
            ``UNDILATED_SEVERAL_VIEW_STEPS``).
        rates: Adam learning rate per fitted parameter (``sh_dc``, ``opacity_logits``,
            ``log_scales``); a parameter left out stays fixed. The default rates go with the
            default steps: where ``iterations`` is None they are scaled by the factor
            :func:`default_steps` gives (rates or steps given are used as given).
        nearby_views: cameras beside the source whose target is the dense set's render
            (0..6; 0 fits the source view alone). None: ``DILATED_NEARBY_VIEWS`` (2) beside
            a file rendered with dilation, ``UNDILATED_NEARBY_VIEWS`` (4) beside one without
            (:func:`nearby_views_for`).
        baseline: how far those cameras move, as a share of the dense set's median depth
            in the source camera.
        nearby_scale: those cameras' image size as a share of the source view's (each side,
            to the nearest pixel; 1: the same size). None: ``SUPERSAMPLED_NEARBY_SCALE``
            where their targets are supersampled, else 1 (:func:`nearby_scale_for`).
        supersample: the dense set's renders beside the source are made at this many
            samples per pixel side and averaged; None: 2 for renders without dilation
            (eps2d 0, SHARP-layout files), whose sub-pixel Gaussians alias, else 1 (the
            dilation already blurs each Gaussian over a pixel).
        antialias: standard deviation, in source-view pixels, by which every Gaussian is
            widened before the fit (:mod:`phgs_cli.fit.antialias`; 0: none). None: by the
            keep ratio (:func:`~phgs_cli.fit.antialias.default_antialias`: 1 px for sets
            kept to at most a quarter of the dense file, or half of a dilated one, else
            0.5 px).
        footprint: weight of the footprint term (:mod:`phgs_cli.fit`): the loss adds ``footprint``
            times the set's summed extent in source-view pixels (:func:`footprint_rates`)
            over the number of image samples; 0: none. Acts through the scales only.
    """

    iterations: int | None = None
    rates: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES.items())
    nearby_views: int | None = None
    baseline: float = 0.1
    nearby_scale: float | None = None
    supersample: int | None = None
    antialias: float | None = None
    footprint: float = DEFAULT_FOOTPRINT_WEIGHT

    def __post_init__(self):
        if self.iterations is not None and not 0 <= self.iterations <= 10_000:
            raise UsageError(f"fit iterations must be 0..10000, got {self.iterations}")
        for name, rate in self.rates:
            if name not in DEFAULT_RATES:
                raise UsageError(f"cannot fit {name!r}; choose from {', '.join(DEFAULT_RATES)}")
            if not (np.isfinite(rate) and rate > 0):
                raise UsageError(f"fit rate for {name} must be > 0, got {rate}")
        if self.nearby_views is not None and not 0 <= self.nearby_views <= MAX_NEARBY_VIEWS:
            raise UsageError(
                f"fit nearby views must be 0..{MAX_NEARBY_VIEWS}, got {self.nearby_views}"
            )
        if not (np.isfinite(self.baseline) and 0 < self.baseline <= 1):
            raise UsageError(f"fit baseline must be in (0, 1], got {self.baseline}")
        ns = self.nearby_scale
        if ns is not None and not (np.isfinite(ns) and 0.125 <= ns <= 1):
            raise UsageError(f"fit view scale must be in [0.125, 1], got {self.nearby_scale}")
        if self.supersample not in (None, 1, 2, 3, 4):
            raise UsageError(f"fit supersample must be 1..4, got {self.supersample}")
        aa = self.antialias
        if aa is not None and not (np.isfinite(aa) and 0 <= aa <= MAX_ANTIALIAS_PX):
            raise UsageError(
                f"fit antialias must be 0..{MAX_ANTIALIAS_PX:g} px, got {self.antialias}"
            )
        if not (np.isfinite(self.footprint) and self.footprint >= 0):
            raise UsageError(f"fit footprint weight must be >= 0, got {self.footprint}")

    @property
    def fits(self) -> bool:
        """Whether the fit runs (any steps, or steps by the keep ratio)."""
        return self.iterations != 0


def default_steps(
    ratio: float | None, eps2d: float | None = None, several: bool = False
) -> tuple[int, float]:
    """The fit's default Adam steps and the factor on the default rates they run at.

    Args:
        ratio: the keep ratio, reduced over dense (None: not known).
        eps2d: the file's rasterizer dilation (None: not known, read as dilated, the
            rasterizer's default).
        several: several source views (the keep ratio does not matter then).

    Returns:
        ``(steps, rate factor)``: a row of ``DILATED_FIT_STEPS`` / ``UNDILATED_FIT_STEPS``,
        or ``*_SEVERAL_VIEW_STEPS`` with several source views, and
        ``UNKNOWN_RATIO_STEPS`` where ``ratio`` is None.
    """
    dilated = eps2d is None or eps2d > 0
    if several:
        return DILATED_SEVERAL_VIEW_STEPS if dilated else UNDILATED_SEVERAL_VIEW_STEPS
    if ratio is None:
        return UNKNOWN_RATIO_STEPS
    table = DILATED_FIT_STEPS if dilated else UNDILATED_FIT_STEPS
    _, steps, scale = next((row for row in table if ratio <= row[0]), table[-1])
    return steps, scale


def default_iterations(ratio: float | None, eps2d: float | None = None) -> int:
    """The fit's default Adam steps for one source view (:func:`default_steps`)."""
    return default_steps(ratio, eps2d)[0]


def fit_iterations(
    options: FitOptions, n_reduced: int, n_dense: int | None, eps2d: float | None = None
) -> int:
    """The Adam steps the fit takes: ``options.iterations``, or where None the default for
    the keep ratio ``n_reduced / n_dense`` (no dense set known: ``DEFAULT_FIT_STEPS``) and
    dilation ``eps2d``."""
    return with_iterations(options, n_reduced, n_dense, eps2d).iterations


def with_iterations(
    options: FitOptions,
    n_reduced: int,
    n_dense: int | None,
    eps2d: float | None = None,
    several: bool = False,
) -> FitOptions:
    """``options`` with the steps filled in where None (:func:`default_steps`), and where
    both the steps and the rates are the defaults, the rates scaled by its factor."""
    if options.iterations is not None:
        return options
    ratio = n_reduced / n_dense if n_dense else None
    steps, scale = default_steps(ratio, eps2d, several)
    rates = options.rates
    if rates == tuple(DEFAULT_RATES.items()):
        rates = tuple((k, r * scale) for k, r in rates)
    return replace(options, iterations=steps, rates=rates)


def target_samples(supersample: int | None, eps2d: float) -> int:
    """Samples per pixel side of the dense set's renders: ``supersample``, or by default 2
    for renders without dilation (eps2d 0, whose sub-pixel Gaussians alias), else 1."""
    return supersample or (2 if eps2d == 0 else 1)


def nearby_views_for(options: FitOptions, eps2d: float) -> int:
    """How many views beside the source the fit uses: ``options.nearby_views``, or by
    default ``UNDILATED_NEARBY_VIEWS`` for a file rendered without dilation (eps2d 0) and
    ``DILATED_NEARBY_VIEWS`` otherwise."""
    if options.nearby_views is not None:
        return options.nearby_views
    return UNDILATED_NEARBY_VIEWS if eps2d == 0 else DILATED_NEARBY_VIEWS


def nearby_scale_for(options: FitOptions, eps2d: float) -> float:
    """The size share of the views beside the source: ``options.nearby_scale``, or by
    default ``SUPERSAMPLED_NEARBY_SCALE`` where their targets are supersampled, else 1."""
    if options.nearby_scale is not None:
        return options.nearby_scale
    supersampled = target_samples(options.supersample, eps2d) > 1
    return SUPERSAMPLED_NEARBY_SCALE if supersampled else 1.0


@dataclass
class FitView:
    """One target of the fit: an image and the camera it is seen from.

    Attributes:
        image: [H, W, 3] target in [0, 1].
        camera: its camera, at the image's size.
        dense_render: True where ``image`` is the dense set's render at ``camera`` with one
            sample a pixel (a view without photo, dilated file): the check reuses it.
    """

    image: np.ndarray
    camera: Camera
    dense_render: bool = False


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
        antialias_tried: the widening the fit started from (0: none), kept or dropped.
        unseen_shrunk: how many Gaussians no fit view shows were scaled by
            ``UNSEEN_SHRINK`` after the fit (:mod:`phgs_cli.fit`).
        nearby_size: ``(width, height)`` of the views beside the source (None: none).
        steps: the Adam steps the fit was given (it may stop sooner).
        rates: the Adam rates it took them at, ``((name, rate), ...)``.
        given_errors: with several source views and at least one round of steps, the mean
            squared error of the set as given at each source view, from the loop's first
            round (empty otherwise).
        dense_render: [H, W, 3] float64 the dense set's render at the source view, clipped
            to [0, 1], where the fit made one beside its dense targets (None otherwise).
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
    antialias_tried: float = 0.0
    unseen_shrunk: int = 0
    nearby_size: tuple[int, int] | None = None
    steps: int = 0
    rates: tuple[tuple[str, float], ...] = ()
    source_psnr: list[tuple[float, float]] = field(default_factory=list)
    given_errors: list[float] = field(default_factory=list)
    dense_render: np.ndarray | None = None
