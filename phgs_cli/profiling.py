"""Named time spans inside a stage, recorded only while a caller collects them.

The pipeline's ``timings_s`` says how long each stage took; a profile (``benchmarks/
bench_compact_time.py --profile``) needs the kernels inside them. :func:`span` costs one
``None`` check when nobody collects, so the kernels' callers wrap their calls in it always.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

_spans: dict[str, list[float]] | None = None


@contextmanager
def collect() -> Iterator[dict[str, list[float]]]:
    """Record every :func:`span` entered inside the block: name -> list of seconds."""
    global _spans
    outer, _spans = _spans, {}
    try:
        yield _spans
    finally:
        _spans = outer


@contextmanager
def span(name: str) -> Iterator[None]:
    """Time the block as ``name`` when a :func:`collect` block is open."""
    if _spans is None:
        yield
        return
    t = time.perf_counter()
    try:
        yield
    finally:
        _spans.setdefault(name, []).append(time.perf_counter() - t)
