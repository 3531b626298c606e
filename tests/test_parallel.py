"""The thread-driven parallel loops: every chunk once, errors raised, forks safe."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from phgs_cli.parallel import for_chunks, for_ranges


def _fill(c, n, out):
    out[c] += c + 1  # += : a chunk run twice would show


def test_every_chunk_runs_exactly_once():
    out = np.zeros(200)
    for_chunks(_fill, 200, out)
    np.testing.assert_array_equal(out, np.arange(1, 201))


@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 1000])
def test_ranges_cover_every_index_once(n):
    out = np.zeros(n, np.int64)

    def mark(lo, hi, arr):
        arr[lo:hi] += 1

    for_ranges(mark, n, out)
    np.testing.assert_array_equal(out, np.ones(n, np.int64))


def test_a_chunk_error_is_raised_in_the_caller():
    def boom(c, n, out):
        if c == 37:
            raise ValueError("chunk 37")
        out[c] = 1

    with pytest.raises(ValueError, match="chunk 37"):
        for_chunks(boom, 64, np.zeros(64))


def _sum_in_child() -> float:
    out = np.zeros(64)
    for_chunks(_fill, 64, out)
    return float(out.sum())


def test_parallel_loops_run_in_a_forked_child_after_the_parent_used_them():
    out = np.zeros(64)
    for_chunks(_fill, 64, out)  # the parent's pool now exists
    with mp.get_context("fork").Pool(1) as pool:
        got = pool.apply_async(_sum_in_child).get(timeout=60)
    assert got == out.sum() == sum(range(1, 65))
