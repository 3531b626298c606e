"""Fixed benchmark splits, defined by seed ranges so every machine generates the same scenes.

The test split is never trained on; the validation split is for model selection. Ranges leave
gaps so a split can grow without overlapping another.
"""

from __future__ import annotations

SPLITS: dict[str, range] = {
    "train": range(0, 10_000),
    "val": range(10_000, 11_000),
    "test": range(20_000, 21_000),
}


def split_seeds(split: str, n: int | None = None, start: int = 0) -> list[int]:
    """The first ``n`` seeds of ``split`` from its ``start``-th seed on (all if ``n`` is None).

    Raises:
        ValueError: unknown split, or more scenes asked for than the split holds.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    r = SPLITS[split]
    stop = len(r) if n is None else start + n
    if start < 0 or stop > len(r):
        raise ValueError(f"split {split!r} holds {len(r)} scenes; asked for {start}..{stop - 1}")
    return list(r[start:stop])


def split_of(seed: int) -> str | None:
    """The split a seed belongs to, or None if it is in no split."""
    for name, r in SPLITS.items():
        if seed in r:
            return name
    return None
