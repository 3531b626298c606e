"""The varied backbone family: draws per seed, SH degree and row order of its files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import random_gaussians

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


def test_wide_rooms_span_their_ranges_and_beyond_the_presets():
    from phgs_cli.synth.scene import ROOM_PRESET, ROOM_WIDE, random_scene

    rooms = [random_scene(np.random.default_rng(s), ROOM_WIDE) for s in range(40)]
    info = [r.info for r in rooms]
    for key, lo_hi in (("width", ROOM_WIDE.width), ("height", ROOM_WIDE.height)):
        got = [i[key] for i in info]
        assert lo_hi[0] <= min(got) and max(got) <= lo_hi[1]
        preset = getattr(ROOM_PRESET, key)
        # Some rooms fall outside the presets' range on each side.
        assert min(got) < preset[0] and max(got) > preset[1]
    ambient = [r.lighting.ambient for r in rooms]
    assert min(ambient) < ROOM_PRESET.ambient[0] and max(ambient) > ROOM_PRESET.ambient[1]
    scales = [i["texture_scale"] for i in info]
    assert min(scales) < 0.7 and max(scales) > 1.8
    # A room's texture sizes are its preset-range draws times the room's one factor.
    room = random_scene(np.random.default_rng(3), ROOM_WIDE)
    same = random_scene(np.random.default_rng(3), ROOM_WIDE)
    assert [t.scale for t in room.textures] == [t.scale for t in same.textures]
    assert "texture_scale" not in random_scene(np.random.default_rng(3)).info


def test_a_wide_scene_draws_the_varied_backbone_in_a_wider_room(tmp_path):
    wide = generate_scene(tmp_path / "w", 11, size=(32, 48), fit_steps=0, family="wide")
    varied = generate_scene(tmp_path / "v", 11, size=(32, 48), fit_steps=0, family="varied")
    assert wide["family"]["name"] == "wide"
    # The backbone draw is the varied family's of the same seed; the room is not.
    assert {k: v for k, v in wide["family"].items() if k != "name"} == {
        k: v for k, v in varied["family"].items() if k != "name"
    }
    on_disk = json.loads((tmp_path / "w" / "meta.json").read_text())
    assert on_disk["scene"]["ranges"]["width"] == [2.2, 11.0] and "ranges" not in varied["scene"]
    with pytest.raises(ValueError, match="wide family simulates Flash3D-layout files only"):
        generate_scene(tmp_path / "s", 11, "sharp", size=(32, 48), family="wide")
