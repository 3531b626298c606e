"""The varied backbone family: draws per seed, SH degree and row order of its files."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_gaussians

from phgs_cli.synth.families import FamilyDraw, apply_family, draw_family
from phgs_cli.synth.generate import generate_scene


def _draw(rng_seed: int) -> FamilyDraw:
    return draw_family(np.random.default_rng(rng_seed))


def test_draws_are_a_function_of_the_stream_and_cover_the_choices():
    assert _draw(3) == _draw(3)
    draws = [_draw(s) for s in range(60)]
    assert {d.sh_degree for d in draws} == {0, 1, 3}
    assert {d.fitted for d in draws} == {True, False}
    assert {d.shuffled for d in draws} == {True, False}
    scale0 = [d.style.scale_factor0 for d in draws]
    assert min(scale0) >= 0.8 and max(scale0) <= 2.6 and np.std(scale0) > 0.3


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_applying_a_draw_sets_the_degree_and_permutes_rows(degree):
    gs = random_gaussians(500, k=3, seed=1)
    draw = FamilyDraw(_draw(0).style, degree, fitted=False, shuffled=True)
    out = apply_family(gs, draw, np.random.default_rng(2))
    assert out.sh_rest.shape == (500, {0: 0, 1: 3, 3: 15}[degree], 3)
    # Same rows in another order: sorting by the means matches every parameter up.
    a, b = np.lexsort(gs.means.T), np.lexsort(out.means.T)
    assert not np.array_equal(out.means, gs.means)
    np.testing.assert_array_equal(out.means[b], gs.means[a])
    np.testing.assert_array_equal(out.opacity_logits[b], gs.opacity_logits[a])
    keep = min(3, out.sh_rest.shape[1])
    np.testing.assert_array_equal(out.sh_rest[b, :keep], gs.sh_rest[a, :keep])
    if degree == 3:
        # The added bands are small, and smaller in band 3 than in band 2.
        band2, band3 = np.abs(out.sh_rest[:, 3:8]).mean(), np.abs(out.sh_rest[:, 8:]).mean()
        assert 0 < band3 < band2 < 0.05


def test_a_varied_scene_records_its_draw_and_keeps_the_rooms_seed(tmp_path):
    meta = generate_scene(tmp_path / "v", 11, size=(32, 48), fit_steps=0, family="varied")
    plain = generate_scene(tmp_path / "p", 11, size=(32, 48), fit_steps=0)
    fam = meta["family"]
    assert fam["name"] == "varied" and plain["family"] == "preset"
    assert meta["scene"] == plain["scene"] and meta["target_frames"] == plain["target_frames"]
    assert (meta["grid"]["order"] == "shuffled") == fam["shuffled"]
    assert (tmp_path / "v" / "source.png").read_bytes() == (
        tmp_path / "p" / "source.png"
    ).read_bytes()
    with pytest.raises(ValueError, match="Flash3D-layout files only"):
        generate_scene(tmp_path / "s", 11, "sharp", size=(32, 48), family="varied")
    with pytest.raises(ValueError, match="unknown family 'odd'"):
        generate_scene(tmp_path / "s", 11, size=(32, 48), family="odd")
