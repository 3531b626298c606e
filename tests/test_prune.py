"""phgs_cli.reduce.prune: the paper's reduction as one call."""

from __future__ import annotations

import numpy as np
import pytest

from phgs_cli.errors import UsageError
from phgs_cli.io.camera import load_camera
from phgs_cli.io.image import load_image
from phgs_cli.io.ply import read_gaussians
from phgs_cli.reduce import prune


def _scene(example_dir):
    gs = read_gaussians(example_dir / "dense.ply")
    img = load_image(example_dir / "source.png")
    cam = load_camera(example_dir / "camera.json").scaled_to(img.shape[1], img.shape[0])
    return gs, img, cam


def test_prune_keeps_floor_of_the_ratio_and_prefers_edges(example_dir):
    gs, img, cam = _scene(example_dir)
    out = prune(gs, img, cam, 0.29, seed=3)
    assert len(out) == 29 * len(gs) // 100  # floor(0.29 N) read as the typed decimal
    again = prune(gs, img, cam, 0.29, seed=3)
    np.testing.assert_array_equal(out.means, again.means)
    # The importance mask draws in proportion to 2E + opacity: the kept set is more opaque
    # than the dense one on average.
    assert out.opacities.mean() > gs.opacities.mean()


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"keep": 0.0}, "keep ratio must be in (0, 1], got 0.0"),
        ({"keep": 1.5}, "keep ratio must be in (0, 1], got 1.5"),
        ({"keep": 0.5, "score": "nope"}, "unknown score 'nope'; choose from "),
    ],
)
def test_prune_refuses_bad_options_in_its_own_terms(example_dir, kw, message):
    gs, img, cam = _scene(example_dir)
    with pytest.raises(UsageError) as exc:
        prune(gs, img, cam, **kw)
    assert str(exc.value).startswith(message)
