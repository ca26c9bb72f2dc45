"""The xy cell grid behind every neighbour search (radio reception, metrics' close pairs)."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy")
def grid_layout(pos, cell):
    """(x0, y0, cell, nx, ny) of an xy grid over ``pos`` with cells of side ≥ ``cell``.

    Cells grow when the fleet is spread wide so there are at most ~4N of them; a search
    over the 3×3 block around a cell still finds every pair closer than the requested side.
    """
    n = pos.shape[0]
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for i in range(n):
        x0 = min(x0, pos[i, 0])
        y0 = min(y0, pos[i, 1])
        x1 = max(x1, pos[i, 0])
        y1 = max(y1, pos[i, 1])
    cell = max(cell, max(x1 - x0, y1 - y0) / (2.0 * np.sqrt(n) + 1.0))
    return x0, y0, cell, int((x1 - x0) / cell) + 1, int((y1 - y0) / cell) + 1
