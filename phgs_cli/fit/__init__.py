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
written. Comparing every iterate by that measure would cost a round of renders per step. The
first round's steps take every view's gradient at the set as given, so that its renders are
also the unfitted set's errors, instead of a round of renders more.

The loop runs on the numpy kernels and a numpy Adam (torch's update rule), so the default
``phgs compact`` never imports torch; ``backend="torch"`` runs the same fit through
``torch.autograd`` and ``torch.optim.Adam``, the reference the tests compare against. The
fit's figures are in docs/how-it-works.md.
"""

from phgs_cli.fit.antialias import (
    DEFAULT_ANTIALIAS_PX,
    UNDILATED_MAX_KEEP_RATIO,
    default_antialias,
    widen_footprints,
)
from phgs_cli.fit.loop import fit_source_view, fit_source_views, footprint_rates, kept_psnr
from phgs_cli.fit.options import (
    DEFAULT_FIT_STEPS,
    DEFAULT_FOOTPRINT_WEIGHT,
    DEFAULT_RATES,
    DILATED_FIT_STEPS,
    DILATED_NEARBY_VIEWS,
    DILATED_SEVERAL_VIEW_STEPS,
    MAX_ANTIALIAS_PX,
    MAX_NEARBY_VIEWS,
    SUPERSAMPLED_NEARBY_SCALE,
    UNDILATED_FIT_STEPS,
    UNDILATED_NEARBY_VIEWS,
    UNDILATED_SEVERAL_VIEW_STEPS,
    UNKNOWN_RATIO_STEPS,
    UNSEEN_SHRINK,
    FitOptions,
    FitResult,
    FitView,
    default_iterations,
    default_steps,
    fit_iterations,
    nearby_scale_for,
    nearby_views_for,
    target_samples,
)
from phgs_cli.fit.views import (
    dense_target,
    dense_targets,
    fit_views,
    median_depth,
    nearby_cameras,
    view_schedule,
)

__all__ = [
    "DEFAULT_ANTIALIAS_PX",
    "default_antialias",
    "DEFAULT_FIT_STEPS",
    "DEFAULT_FOOTPRINT_WEIGHT",
    "DEFAULT_RATES",
    "DILATED_FIT_STEPS",
    "DILATED_NEARBY_VIEWS",
    "DILATED_SEVERAL_VIEW_STEPS",
    "MAX_ANTIALIAS_PX",
    "MAX_NEARBY_VIEWS",
    "SUPERSAMPLED_NEARBY_SCALE",
    "UNDILATED_FIT_STEPS",
    "UNDILATED_MAX_KEEP_RATIO",
    "UNDILATED_NEARBY_VIEWS",
    "UNDILATED_SEVERAL_VIEW_STEPS",
    "UNKNOWN_RATIO_STEPS",
    "UNSEEN_SHRINK",
    "FitOptions",
    "FitResult",
    "FitView",
    "default_iterations",
    "default_steps",
    "dense_target",
    "dense_targets",
    "fit_iterations",
    "fit_source_view",
    "fit_source_views",
    "fit_views",
    "footprint_rates",
    "kept_psnr",
    "median_depth",
    "nearby_cameras",
    "nearby_scale_for",
    "nearby_views_for",
    "target_samples",
    "view_schedule",
    "widen_footprints",
]
