"""Batches of scenes: manifest rows run in this process (:mod:`.rows`) or on Dask
(:mod:`.cluster`), and the check that skips rows already done (:mod:`.resume`).

Dask is imported only by :mod:`.cluster`, only when a client is used.
"""

from phgs_cli.batch.rows import (
    LOCAL,
    RowResult,
    compact_many,
    compact_row,
    input_size,
    row_options,
    run_row,
)

__all__ = [
    "LOCAL",
    "RowResult",
    "compact_many",
    "compact_row",
    "input_size",
    "row_options",
    "run_row",
]
