"""Weighted sampling without replacement: keep exactly m of N items.

Efraimidis & Spirakis (2006): draw ``u_i ~ U(0, 1)`` and keep the m largest keys
``u_i ** (1 / w_i)``. This is distributed exactly like drawing items one at a time with
probability proportional to weight among those left (successive sampling), runs in O(N)
with ``argpartition``, and is deterministic for a seed. Keys are compared as
``log(u_i) / w_i`` to stay finite for tiny weights.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction

import numpy as np

from phgs_cli.errors import UsageError


def weighted_sample(weights: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
    """Indices of ``m`` items drawn without replacement with probability proportional to weight.

    Items of weight 0 are drawn only once every positive-weight item is taken, uniformly
    among themselves.

    Args:
        weights: [N] non-negative finite weights.
        m: how many to keep, ``0 <= m <= N``.
        seed: the random seed.

    Returns:
        [m] int64 indices, sorted ascending (so kept items keep their input order).
    """
    w = np.asarray(weights, dtype=np.float64)
    n = len(w)
    if not 0 <= m <= n:
        raise ValueError(f"cannot keep {m} of {n} items")
    if np.any(~np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and non-negative")
    rng = np.random.default_rng(seed)
    # keys = log(u) / w with u = 1 - random() in (0, 1], so log never sees 0. Computed in
    # place in one buffer: a SHARP-size file would otherwise hold six [N] float64 temporaries.
    keys = rng.random(n)
    np.subtract(1.0, keys, out=keys)
    np.log(keys, out=keys)
    positive = w > 0
    n_pos = int(positive.sum())
    if n_pos == n:
        keys /= w
    else:
        np.divide(keys, w, out=keys, where=positive)
        keys[~positive] = -np.inf
    if m <= n_pos:
        if m == n:
            return np.arange(n, dtype=np.int64)
        np.negative(keys, out=keys)
        chosen = np.argpartition(keys, m - 1)[:m] if m else np.empty(0, dtype=np.int64)
    else:
        zeros = np.flatnonzero(~positive)
        fill = rng.permutation(zeros)[: m - n_pos]
        chosen = np.concatenate([np.flatnonzero(positive), fill])
    chosen.sort()
    return chosen.astype(np.int64, copy=False)


def stratified_uniform_sample(groups: np.ndarray, per_group: dict[int, int], seed: int = 0):
    """Uniform sampling without replacement of ``per_group[g]`` items from each group ``g``.

    Args:
        groups: [N] int group label of each item.
        per_group: how many to take from each label.

    Returns:
        Sorted [sum(per_group)] int64 indices.
    """
    rng = np.random.default_rng(seed)
    out = []
    for g, k in sorted(per_group.items()):
        members = np.flatnonzero(groups == g)
        out.append(rng.choice(members, size=k, replace=False))
    return np.sort(np.concatenate(out)).astype(np.int64) if out else np.empty(0, np.int64)


def budget_bytes(max_mb: float) -> int:
    """The bytes of a ``--max-mb`` budget: 10**6 a megabyte, of the decimal the user typed.

    Raises:
        UsageError: not a positive number.
    """
    if not (isinstance(max_mb, (int, float)) and math.isfinite(max_mb) and max_mb > 0):
        raise UsageError(f"--max-mb must be positive, got {max_mb}")
    return math.floor(Fraction(repr(float(max_mb))) * 10**6)


def keep_count(
    n: int,
    *,
    keep: float | None = None,
    count: int | None = None,
    max_mb: float | None = None,
    fits: Callable[[int], int] | None = None,
) -> int:
    """How many Gaussians to keep: ``floor(r * N)``, an exact count, or a file-size budget.

    ``keep`` is read as the decimal the user typed (``0.29 * 100`` keeps 29, not 28).
    ``max_mb`` is in megabytes of 10**6 bytes (:func:`budget_bytes`) of the file written;
    ``fits(max_bytes)`` says how many Gaussians such a file holds
    (:func:`phgs_cli.io.formats.budget.count_within`). Without ``fits`` a budget is only
    checked, and all ``n`` are kept.

    Raises:
        UsageError: none or several of the options, or a value out of range.
    """
    given = [x is not None for x in (keep, count, max_mb)]
    if sum(given) > 1:
        raise UsageError("give only one of --keep, --count, --max-mb")
    if keep is None and count is None and max_mb is None:
        raise UsageError("give one of --keep R, --count M or --max-mb X")
    if keep is not None:
        if not (isinstance(keep, (int, float)) and math.isfinite(keep) and 0 < keep <= 1):
            raise UsageError(f"keep ratio must be in (0, 1], got {keep}")
        m = math.floor(Fraction(repr(float(keep))) * n)
    elif count is not None:
        if count < 1:
            raise UsageError(f"--count must be at least 1, got {count}")
        m = min(int(count), n)
    else:
        max_bytes = budget_bytes(max_mb)
        m = n if fits is None else min(n, fits(max_bytes))
    if m < 1:
        raise UsageError(f"that keeps 0 of {n} Gaussians; ask for more")
    return m
