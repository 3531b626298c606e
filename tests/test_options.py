"""phgs_cli.options: CompactOptions made of each stage's options, and the CLI reading them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phgs_cli.errors import UsageError
from phgs_cli.fit import FitOptions
from phgs_cli.options import (
    CompactOptions,
    Limits,
    OutputOptions,
    ReduceOptions,
    RefinerOptions,
    replace_field,
)
from phgs_cli.reduce.merge_options import MergeOptions

# Each compact flag with a default, and the field of CompactOptions it sets.
FLAG_FIELDS = {
    "--method": ("reduce", "method"),
    "--score": ("reduce", "score"),
    "--seed": ("reduce", "seed"),
    "--fit-steps": ("fit", "iterations"),
    "--fit-views": ("fit", "nearby_views"),
    "--antialias": ("fit", "antialias"),
    "--footprint": ("fit", "footprint"),
    "--refine-steps": ("refiner", "steps"),
    "--weights": ("refiner", "weights"),
    "--refine-size": ("refiner", "size"),
    "--eps2d": ("refiner", "eps2d"),
    "--check": ("refiner", "check"),
    "--format": ("output", "format"),
    "--spz-version": ("output", "spz_version"),
    "--ply-format": ("output", "ply_format"),
    "--sh-degree": ("output", "sh_degree"),
    "--drop-normals": ("output", "drop_normals"),
    "--max-megapixels": ("limits", "max_image_megapixels"),
    "--drop-invalid": ("limits", "drop_invalid"),
    "--keep": ("reduce", "keep"),
    "--count": ("reduce", "count"),
    "--max-mb": ("reduce", "max_mb"),
}


def _compact_command():
    import typer

    from phgs_cli.cli.app import app

    return typer.main.get_command(app).get_command(None, "compact")


def test_every_cli_default_is_the_library_default():
    defaults = CompactOptions()
    params = {p.opts[0]: p for p in _compact_command().params if p.opts}
    for flag, (group, name) in FLAG_FIELDS.items():
        assert flag in params, flag
        assert params[flag].default == getattr(getattr(defaults, group), name), flag


def test_the_defaults_are_what_the_docs_promise():
    # docs/library.md and docs/commands.md state these; a change must change them too.
    opts = CompactOptions()
    assert opts.reduce.method == "merge" and opts.reduce.keep is None
    # None: by the keep ratio, and by the file's dilation.
    assert (opts.fit.iterations, opts.fit.nearby_views) == (None, None)
    assert opts.refiner.steps is None and opts.refiner.size == 512
    assert opts.limits.max_image_megapixels == 100.0
    assert opts.output.spz_version == 4 and opts.merge == MergeOptions()


def test_merge_options_are_checked_like_the_other_parts():
    assert CompactOptions(merge=MergeOptions(cost="l2")).merge.cost == "l2"
    expected = "CompactOptions.merge must be a MergeOptions, got NoneType"
    with pytest.raises(UsageError, match=expected):
        CompactOptions(merge=None)


def test_replace_field_follows_dotted_paths():
    opts = CompactOptions(reduce=ReduceOptions(keep=0.5))
    got = replace_field(opts, "fit.iterations", 3)
    assert got.fit.iterations == 3 and got.fit.nearby_views == opts.fit.nearby_views
    assert opts.fit.iterations is None  # the original is untouched
    assert replace_field(opts, "merge.edge_weight", 0.0).merge.edge_weight == 0.0
    assert replace_field(opts, "fit.rates", [["sh_dc", 0.1]]).fit.rates == (("sh_dc", 0.1),)
    assert replace_field(opts, "reduce", ReduceOptions(count=7)).reduce.count == 7
    with pytest.raises(UsageError, match="FitOptions has no field 'steps'; choose from"):
        replace_field(opts, "fit.steps", 3)
    with pytest.raises(UsageError, match="CompactOptions has no field 'fit_steps'"):
        replace_field(opts, "fit_steps", 3)
    with pytest.raises(UsageError, match="fit iterations must be 0..10000, got -1"):
        replace_field(opts, "fit.iterations", -1)
    with pytest.raises(UsageError, match="has no fields"):
        replace_field(opts, "limits.drop_invalid.x", 1)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: ReduceOptions(method="delete"), "unknown method 'delete'"),
        (lambda: RefinerOptions(size=8), "--refine-size must be 0 (full size) or at least 16"),
        (lambda: OutputOptions(sh_degree=4), "--sh-degree must be 0, 1, 2 or 3, got 4"),
        (lambda: Limits(max_image_megapixels=float("nan")), "--max-megapixels must be"),
        (lambda: CompactOptions(refiner=FitOptions()), "CompactOptions.refiner must be a Refiner"),
    ],
)
def test_options_refuse_bad_values_when_built(build, message):
    with pytest.raises(UsageError, match=message.replace("(", r"\(").replace(")", r"\)")):
        build()


def test_merge_options_reach_the_merge(example_dir):
    from phgs_cli.io.camera import load_camera
    from phgs_cli.io.image import load_image
    from phgs_cli.io.ply import read_gaussians
    from phgs_cli.pipeline import compact_gaussians
    from phgs_cli.reduce.merge import merge_reduce

    dense = read_gaussians(example_dir / "dense.ply")
    gs = dense.subset(np.arange(0, len(dense), 8))
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    no_fit, no_refiner = FitOptions(iterations=0), RefinerOptions(steps=0)
    base = CompactOptions(reduce=ReduceOptions(keep=0.5), fit=no_fit, refiner=no_refiner)
    guided, _ = compact_gaussians(gs, img, cam, base)
    # Without the edge term (and at depth power 0) the merge no longer sees the image: it is
    # the plain merge of the set alone.
    blind = replace(base, merge=MergeOptions(edge_weight=0.0))
    got, _ = compact_gaussians(gs, img, cam, blind)
    plain = merge_reduce(gs, len(gs) // 2).gaussians
    np.testing.assert_array_equal(got.means, plain.means)
    assert not np.array_equal(guided.means, got.means)
