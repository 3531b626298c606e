"""Property-based fuzzing of the PLY reader: any mutant of a valid file is either read into a
valid GaussianSet (that writes back and reads again to the same values) or refused with a
PhgsError; never another exception, never a hang (Hypothesis's deadline).

Seeds: INRIA (SH degree 3, normals), Flash3D-like (SH degree 1, big-endian), SHARP (with its
camera elements), ASCII (with a face list element) and a file with lists of varying length.
Mutations: byte flips, truncations, inserted, removed and duplicated header lines, changed
element counts and property types, spliced bytes. Bounded to about a minute in all.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from helpers import random_gaussians
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from ply_mutants import mutate

from phgs_cli.cli import main
from phgs_cli.errors import PhgsError
from phgs_cli.io.ply import read_gaussians, write_gaussians
from phgs_cli.io.ply.sharp import sharp_header
from phgs_cli.stats import file_stats


def _with_face(raw: bytes, faces: list[list[int]], ascii_body: bool) -> bytes:
    end = raw.index(b"end_header\n")
    decl = f"element face {len(faces)}\nproperty list uchar int vertex_indices\n".encode()
    if ascii_body:
        body = "".join(" ".join(map(str, [len(f), *f])) + "\n" for f in faces).encode()
    else:
        body = b"".join(bytes([len(f)]) + np.array(f, "<i4").tobytes() for f in faces)
    return raw[:end] + decl + raw[end:] + body


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, bytes]:
    root = tmp_path_factory.mktemp("seeds")
    out = {}
    files = {
        "inria": (random_gaussians(12, k=15, normals=True), "binary_little_endian"),
        "flash3d": (random_gaussians(16, k=3, seed=1), "binary_big_endian"),
        "sharp": (
            random_gaussians(10, k=0, seed=2, header=sharp_header(10, 64, 48, 50.0)),
            "binary_little_endian",
        ),
        "ascii": (random_gaussians(6, k=0, seed=3), "ascii"),
    }
    for name, (gs, fmt) in files.items():
        p = root / f"{name}.ply"
        write_gaussians(gs, p, format=fmt)
        out[name] = p.read_bytes()
    out["ascii"] = _with_face(out["ascii"], [[0, 1, 2], [3, 4, 5]], ascii_body=True)
    out["varying"] = _with_face(out["inria"], [[0, 1, 2], [], [3, 4, 5, 6]], ascii_body=False)
    return out


@st.composite
def mutants(draw, seed: bytes) -> tuple[bytes, bool]:
    return mutate(seed, lambda a, b: draw(st.integers(a, b)))


def check_mutant(path, data: bytes, must_refuse: bool, seed_set) -> str:
    path.write_bytes(data)
    try:
        gs = read_gaussians(path)
        stats = file_stats(path)
    except PhgsError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
        event("refused")
        return "refused"
    event("accepted")
    assert stats["gaussians"] == len(gs) > 0
    if must_refuse:
        # A change that a reader can always detect may only pass if it changed nothing.
        assert_same_values(gs, seed_set)
    # Whatever was accepted writes back and reads again to the same values.
    again_path = path.with_name("again.ply")
    write_gaussians(gs, again_path)
    again = read_gaussians(again_path)
    assert_same_values(again, gs)
    return "accepted"


def assert_same_values(gs, ref) -> None:
    assert len(gs) == len(ref)
    for a, b in zip(gs.param_arrays().values(), ref.param_arrays().values(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert gs.extra.keys() == ref.extra.keys()
    for k in gs.extra:
        np.testing.assert_array_equal(gs.extra[k], ref.extra[k])


FUZZ = settings(
    # PHGS_FUZZ_EXAMPLES=5000 for a longer hunt; 300 per seed keeps CI near 30 s.
    max_examples=int(os.environ.get("PHGS_FUZZ_EXAMPLES", "300")),
    deadline=2000,  # ms per example: a mutant that makes the reader crawl fails the test
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    # The same mutants on every run, so CI cannot flake; PHGS_FUZZ_RANDOM=1 for new ones.
    derandomize=not os.environ.get("PHGS_FUZZ_RANDOM"),
    database=None,
)


@pytest.mark.parametrize("name", ["inria", "flash3d", "sharp", "ascii", "varying"])
def test_mutants_read_or_refuse(seeds, tmp_path_factory, name):
    root = tmp_path_factory.mktemp("mutants")
    path = root / "m.ply"
    # Its own file: a read set maps its file, so rewriting that file would change it.
    (root / "seed.ply").write_bytes(seeds[name])
    seed_set = read_gaussians(root / "seed.ply")
    seen = {"accepted": 0, "refused": 0}

    @FUZZ
    @given(mutant=mutants(seeds[name]))
    def run(mutant):
        seen[check_mutant(path, *mutant, seed_set)] += 1

    run()
    # Both outcomes occur: the mutants reach the body checks, not only the first line.
    assert seen["accepted"] > 0 and seen["refused"] > 0, seen
    print(name, seen)


def test_seeds_are_valid(seeds, tmp_path):
    for name, data in seeds.items():
        p = tmp_path / f"{name}.ply"
        p.write_bytes(data)
        assert len(read_gaussians(p)) > 0, name


@pytest.mark.parametrize("name", ["sharp", "ascii"])
def test_mutants_through_the_stats_command(seeds, tmp_path_factory, capsys, name):
    """The CLI entry: one JSON document always; exit 1 with its error entry and one stderr
    line for a refused file."""
    path = tmp_path_factory.mktemp("cli") / "m.ply"

    @settings(FUZZ, max_examples=max(20, FUZZ.max_examples // 5))
    @given(mutant=mutants(seeds[name]))
    def run(mutant):
        path.write_bytes(mutant[0])
        code = main(["stats", "--json", str(path)])
        cap = capsys.readouterr()
        (doc,) = json.loads(cap.out)["files"]
        if code == 0:
            assert doc["gaussians"] > 0
        else:
            assert code == 1 and doc["error"].startswith(f"{path}: ")
            assert cap.err.startswith(f"phgs: {path}: ") and cap.err.count("\n") == 1

    run()


def test_degenerate_geometry_merges_to_a_finite_exact_count():
    """ply_mutants.degenerate's edits (coincident centres, overflowing and denormal values,
    extreme rotations and opacities, everything behind the camera) through the merge: the
    valid Gaussians merge to exactly floor(r N) finite ones, in few passes."""
    from dataclasses import replace

    from helpers import random_gaussians
    from ply_mutants import degenerate

    from phgs_cli.reduce.merge import merge_reduce

    base = random_gaussians(300, seed=8)

    @settings(FUZZ, max_examples=max(20, FUZZ.max_examples // 10))
    @given(st.data())
    def run(data):
        params = {k: v.copy() for k, v in base.param_arrays().items()}
        with np.errstate(all="ignore"):
            edits = degenerate(params, lambda a, b: data.draw(st.integers(a, b)))
        gs = replace(base, **params)
        gs = gs.subset(~gs.invalid_mask())
        for e in edits:
            event(e)
        if len(gs) < 2:
            return
        res = merge_reduce(gs, len(gs) // 2)
        assert len(res.gaussians) == len(gs) // 2
        assert not res.gaussians.invalid_mask().any(), edits
        assert res.passes <= 8, (edits, res.passes)

    run()
