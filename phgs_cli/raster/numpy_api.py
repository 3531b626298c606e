"""The rasterizer on numpy arrays: project -> bin into tiles -> composite, and the backward.

Forward: project (per Gaussian) -> bin into tiles -> composite (per tile). Backward: per-tile
re-traversal -> per-Gaussian reduction -> projection backward. All kernels run in float32 on
the pixels (gsplat's precision). Nothing here imports torch: renders, scores and the source-view
fit run on these calls; :mod:`phgs_cli.raster.function` wraps them for autograd.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phgs_cli.profiling import span
from phgs_cli.raster import fixed
from phgs_cli.raster.backward import (
    N_COLOUR_GRAD,
    N_GRAD,
    colour_backward,
    raster_backward,
    reduce_colour_gradients,
    reduce_gradients,
)
from phgs_cli.raster.consts import DEFAULT_EPS2D, DEPTH_ALPHA_EPS, FAR, NEAR
from phgs_cli.raster.fixed import FixedView
from phgs_cli.raster.forward import raster_forward, reduce_pairs
from phgs_cli.raster.project import PROJ_COLS, project_backward, project_forward
from phgs_cli.raster.scratch import TRANSIENT, Scratch, empty, zeros, zeros_parts
from phgs_cli.raster.tiles import bin_gaussians, depth_candidates, depth_key


@dataclass
class Settings:
    """Camera and rasterization settings, as plain numbers the kernels take."""

    view: np.ndarray  # [4, 4] float64 world-to-camera
    campos: np.ndarray  # [3] float64 camera centre in world
    intr: np.ndarray  # [6] float64 fx, fy, cx, cy, width, height
    width: int
    height: int
    degree: int
    eps2d: float
    near: float
    far: float

    @classmethod
    def make(cls, camera, degree, eps2d, near, far) -> Settings:
        view = np.ascontiguousarray(camera.world_to_camera, dtype=np.float64)
        campos = -view[:3, :3].T @ view[:3, 3]
        intr = np.array(
            [camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height], np.float64
        )
        return cls(
            view, campos, intr, int(camera.width), int(camera.height), int(degree),
            float(eps2d), float(near), float(far),
        )  # fmt: skip


def forward_numpy(
    means, quats, log_scales, logits, sh, s: Settings, weights: bool = True, candidates=None,
    scratch=None,
):  # fmt: skip
    """Render with the kernels from float32 numpy arrays (``weights`` False: no
    ``weight_sum``, None in the dict, which saves a pass over the tile lists; ``candidates``:
    ``tiles.depth_candidates`` at ``s``'s pose, None: sorted here; ``scratch``: buffers
    reused from the render before, :class:`phgs_cli.raster.scratch.Scratch`, whose dict's
    arrays this render's overwrite; None: new arrays).

    Returns:
        dict of numpy arrays: ``color`` [H, W, 3] (premultiplied), ``trans`` [H, W],
        ``depth`` [H, W] (sum of w z), ``last`` [H, W], ``radii`` [N, 2], ``weight_sum`` [N],
        and for the backward ``order`` (visible Gaussians front to back), ``proj`` (their
        packed rows in that order), ``offsets``, ``ids`` (tile lists into ``proj``).
    """
    n = means.shape[0]
    proj = empty(scratch, TRANSIENT, (n, PROJ_COLS), np.float32)  # dead once binned
    radii = empty(scratch, "radii", (n, 2), np.int32)
    with span("raster.project"):
        project_forward(
            means, quats, log_scales, logits, sh, s.degree, s.view, s.campos, s.intr,
            s.eps2d, s.near, s.far, proj, radii,
        )  # fmt: skip
    return _bin_and_composite(proj, radii, s.width, s.height, candidates, weights, scratch)


def _bin_and_composite(proj, radii, width, height, candidates=None, weights=True, scratch=None):
    """The pixel stage of a render from the packed projection (``forward_numpy``'s dict;
    ``weights`` False: ``weight_sum`` None)."""
    with span("raster.bin"):
        order, proj_s, offsets, ids = bin_gaussians(proj, radii, width, height, candidates,
                                                    scratch)  # fmt: skip
    return _composite(proj_s, order, offsets, ids, radii, width, height, weights, scratch)


def _composite(proj_s, order, offsets, ids, radii, width, height, weights, scratch=None):
    """Composite binned rows (``proj_s`` = the rows of ``order``) into the render's dict
    (``scratch``: where the per-pair weights live, :mod:`phgs_cli.raster.scratch`)."""
    h, w = height, width
    color = np.empty((h, w, 3), np.float32)
    trans = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32)
    last = np.empty((h, w), np.int32)
    pair_w = zeros(scratch, TRANSIENT, (ids.shape[0],), np.float32)
    with span("raster.composite"):
        raster_forward(proj_s, offsets, ids, w, h, color, trans, depth, last, pair_w)
    weight_sum = None
    if weights:
        weight_sum = np.zeros(radii.shape[0], np.float64)
        weight_sum[order] = reduce_pairs(ids, pair_w, len(order))[:, 0]
    return {
        "color": color, "trans": trans, "depth": depth, "last": last, "radii": radii,
        "weight_sum": weight_sum, "proj": proj_s, "order": order, "offsets": offsets,
        "ids": ids,
    }  # fmt: skip


def fixed_view(means, quats, sh, s: Settings, order=None, into=None) -> FixedView:
    """The part of the projection at ``s``'s camera that scales, opacity and colour DC leave
    fixed (:mod:`phgs_cli.raster.fixed`; ``order``: ``tiles.depth_candidates`` there, None:
    sorted here; ``into``: an earlier view's part whose tables it takes over)."""
    with span("raster.prepare"):
        return fixed.prepare(
            means, quats, sh, s.degree, s.view, s.campos, s.intr, s.eps2d, s.near, s.far,
            order, into,
        )  # fmt: skip


def forward_fixed(fv: FixedView, log_scales, logits, sh_dc, width: int, height: int):
    """``forward_numpy`` where only scales, opacity and colour DC differ from ``fv``'s set
    (``weight_sum`` None).

    Args:
        fv: the view's fixed part (:func:`phgs_cli.raster.fixed.prepare`).
        log_scales [N, 3], logits [N], sh_dc [N, 3]: float32 (any strides).
    """
    n = log_scales.shape[0]
    proj = np.empty((n, PROJ_COLS), np.float32)
    radii = np.empty((n, 2), np.int32)
    with span("raster.project"):
        fixed.project(fv, log_scales, logits, sh_dc, proj, radii)
    # The fit reads no blending weights.
    return _bin_and_composite(proj, radii, width, height, fv.order, weights=False)


def forward_binned(
    fv: FixedView, bins, log_scales, logits, sh_dc, width: int, height: int, scratch=None
):
    """``forward_fixed`` through tile lists kept from an earlier step
    (:class:`phgs_cli.raster.fixed.ViewBins`): the same images, without binning again.

    Args:
        scratch: buffers reused from the step before (:class:`phgs_cli.raster.scratch.Scratch`;
            the dict's arrays of the render before through the same scratch are overwritten);
            None: new arrays.

    Returns:
        ``forward_fixed``'s dict, or None where a Gaussian drawn is not in the lists (they
        must be made again: :func:`phgs_cli.raster.fixed.bin_view`).
    """
    n = log_scales.shape[0]
    proj_s = empty(scratch, "proj_s", (len(bins.order), PROJ_COLS), np.float32)
    radii = empty(scratch, "radii", (n, 2), np.int32)
    with span("raster.project"):
        if not fixed.project_binned(fv, bins, log_scales, logits, sh_dc, proj_s, radii, scratch):
            return None
    return _composite(proj_s, bins.order, bins.offsets, bins.ids, radii, width, height, False,
                      scratch)  # fmt: skip


def backward_fixed(
    fv: FixedView, log_scales, logits, sh_dc, fwd, v_color, width, height, scratch=None
):
    """Gradients (float64) of ``log_scales`` [N, 3], ``logits`` [N] and ``sh_dc`` [N, 3] from
    the colour image's gradient ``v_color`` [H, W, 3] (alpha and depth take none).

    ``scratch``: as :func:`forward_binned`'s (the gradients of the step before through it are
    overwritten)."""
    vg = colour_gradients(fwd, v_color, width, height, scratch)
    n = log_scales.shape[0]
    # The per-pair gradients are summed into vg by now: their buffer takes the outputs.
    out = zeros_parts(scratch, TRANSIENT, [((n, 3), np.float64), ((n,), np.float64),
                                           ((n, 3), np.float64)])  # fmt: skip
    with span("raster.backward.project"):
        fixed.project_backward(fv, log_scales, logits, sh_dc, fwd["radii"], vg, *out)
    return out


def colour_gradients(fwd, v_color, width, height, scratch=None):
    """[N, N_COLOUR_GRAD] float64 gradients of the conic, opacity and colour of the packed
    projection from the colour image's alone (``pixel_gradients``' columns 2-8;
    ``scratch``: as :func:`backward_fixed`'s)."""
    ids = fwd["ids"]
    pair_grad = zeros(scratch, TRANSIENT, (ids.shape[0], N_COLOUR_GRAD), np.float32)
    with span("raster.backward.composite"):
        colour_backward(fwd["proj"], fwd["offsets"], ids, width, height, fwd["trans"],
                        fwd["last"], v_color, pair_grad)  # fmt: skip
    vg = zeros(scratch, "vg", (fwd["radii"].shape[0], N_COLOUR_GRAD), np.float64)
    reduce_colour_gradients(ids, fwd["order"], pair_grad, vg)
    return vg


def pixel_gradients(fwd, v_color, v_alpha, v_depth, width, height):
    """[N, N_GRAD] float64 gradients of the packed projection's quantities (None: zero)."""
    ids = fwd["ids"]
    zeros = None
    if v_alpha is None or v_depth is None:
        zeros = np.zeros((height, width), np.float32)
    pair_grad = np.zeros((ids.shape[0], N_GRAD), np.float32)
    with span("raster.backward.composite"):
        raster_backward(
            fwd["proj"], fwd["offsets"], ids, width, height, fwd["trans"], fwd["last"],
            v_color, zeros if v_alpha is None else v_alpha,
            zeros if v_depth is None else v_depth, pair_grad,
        )  # fmt: skip
    vg = np.zeros((fwd["radii"].shape[0], N_GRAD), np.float64)
    reduce_gradients(ids, fwd["order"], pair_grad, vg)
    return vg


def backward_numpy(params, fwd, v_color, v_alpha, v_depth, s: Settings):
    """Parameter gradients (float64 numpy, shaped as ``params``) from image gradients."""
    means, quats, log_scales, logits, sh = params
    vg = pixel_gradients(fwd, v_color, v_alpha, v_depth, s.width, s.height)
    out = [np.zeros(a.shape, np.float64) for a in params]
    with span("raster.backward.project"):
        project_backward(
            means, quats, log_scales, logits, sh, s.degree, s.view, s.campos, s.intr, s.eps2d,
            fwd["radii"], vg, *out,
        )  # fmt: skip
    return out


def gaussian_arrays(gs) -> list[np.ndarray]:
    """A GaussianSet's ``means, quats, log_scales, opacity_logits, sh`` as float32 arrays."""
    sh = np.concatenate([gs.sh_dc[:, None, :], gs.sh_rest], axis=1)
    return [
        np.ascontiguousarray(a, dtype=np.float32)
        for a in (gs.means, gs.quats, gs.log_scales, gs.opacity_logits, sh)
    ]


def render_layers(
    gs, camera, *, eps2d: float = DEFAULT_EPS2D, background=(0.0, 0.0, 0.0), near=0.01, far=1e10
) -> dict[str, np.ndarray]:
    """A GaussianSet's render at ``camera``, as :func:`phgs_cli.raster.rasterize` makes it.

    Returns:
        float32 ``image`` [H, W, 3] over ``background`` (not clipped), ``alpha`` [H, W] and
        expected ``depth`` [H, W].
    """
    s = Settings.make(camera, gs.sh_degree, eps2d, near, far)
    fwd = forward_numpy(*gaussian_arrays(gs), s, weights=False)  # no blending weights read
    alpha = 1.0 - fwd["trans"]
    image = fwd["color"] + (1.0 - alpha)[..., None] * np.asarray(background, np.float32)
    depth = fwd["depth"] / np.maximum(alpha, np.float32(DEPTH_ALPHA_EPS))
    return {"image": image, "alpha": alpha, "depth": depth}


def render_colors(gs, cameras, eps2d: float = DEFAULT_EPS2D) -> list[np.ndarray]:
    """The set's renders over black at each camera, [H, W, 3] float32 each, not clipped:
    ``render_numpy``'s images, with the set's arrays gathered once for all the cameras (a
    file's columns are strided views, and gathering them costs a share of each render)."""
    if not cameras:
        return []
    arrays = gaussian_arrays(gs)
    settings = [Settings.make(c, gs.sh_degree, eps2d, NEAR, FAR) for c in cameras]
    order = shared_depth_order(arrays[0], settings)
    scratch = Scratch()  # each render's colour is its own array
    return [forward_numpy(*arrays, s, False, order(s), scratch)["color"] for s in settings]


def shared_depth_order(means, settings: list[Settings] | None = None):
    """``Settings -> tiles.depth_candidates`` of the [N, 3] float32 ``means`` there, sorted
    once per depth row and clipping planes (:func:`phgs_cli.raster.tiles.depth_key`): the
    renders of one set at several poses that share them (the views beside a source) share
    one depth sort.

    Args:
        settings: the poses to be rendered; one that no other shares then gets None (its
            binning sorts the Gaussians it draws, fewer than the candidates). None: every
            pose gets its order.
    """
    memo = {}

    def key(s: Settings):
        return depth_key(s.view), s.near, s.far

    keys = None if settings is None else [key(s) for s in settings]

    def order(s: Settings):
        k = key(s)
        if keys is not None and keys.count(k) < 2:
            return None
        if k not in memo:
            memo[k] = depth_candidates(means, s.view, s.near, s.far)
        return memo[k]

    return order


def render_numpy(
    gs, camera, *, eps2d: float = DEFAULT_EPS2D, background=(0.0, 0.0, 0.0), near=0.01, far=1e10
) -> np.ndarray:
    """[H, W, 3] float32 render of a GaussianSet over ``background`` (not clipped)."""
    layers = render_layers(gs, camera, eps2d=eps2d, background=background, near=near, far=far)
    return layers["image"]


def render_image(gs, camera, eps2d: float | None = None, background=(0.0, 0.0, 0.0)) -> np.ndarray:
    """[H, W, 3] float64 render of a GaussianSet clipped to ``[0, 1]``, as metrics take it.

    ``eps2d`` None: the set's own default (:func:`phgs_cli.raster.default_eps2d`).
    """
    from phgs_cli.raster import default_eps2d

    eps2d = default_eps2d(gs) if eps2d is None else eps2d
    out = render_numpy(gs, camera, eps2d=eps2d, background=background)
    return np.clip(out.astype(np.float64), 0.0, 1.0)
