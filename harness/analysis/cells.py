"""Independent cells of an analysis grid, computed in this process or in a pool.

The stability map and the operating envelope each evaluate one lifted loop per cell;
the cells share nothing, so ``jobs`` processes take them in chunks of about a quarter
of each process's share, in the cells' order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

Cell = TypeVar("Cell")
Row = TypeVar("Row")


def map_cells(fn: Callable[[Cell], Row], cells: Sequence[Cell], jobs: int = 1) -> list[Row]:
    """``[fn(c) for c in cells]``, in ``jobs`` processes when ``jobs`` > 1 (``fn`` and the
    cells must then pickle)."""
    if jobs <= 1 or len(cells) < 2:
        return [fn(c) for c in cells]
    with ProcessPoolExecutor(max_workers=min(jobs, len(cells))) as pool:
        chunk = max(1, math.ceil(len(cells) / (4 * jobs)))
        return list(pool.map(fn, cells, chunksize=chunk))
