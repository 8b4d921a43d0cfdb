"""A straightforward NumPy implementation of the TOPS closed form, independent of the
Rust core: the oracle the tests compare the core against, and the baseline of
``benches/bench_descriptor.py``.  Use :func:`thor.descriptor.diagrams` in real work.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from thor.params import TopsParams

__all__ = ["numpy_diagrams"]


def numpy_diagrams(points: NDArray[np.float64], params: TopsParams | None = None) -> list[NDArray[np.float64]]:
    """TOPS diagrams of an (n, 3) cloud, as :func:`thor.descriptor.diagrams` returns them:
    rotate by -alpha about y, translate to the first octant, slice by sigma1, quantize by
    sigma2, and emit (x', x' + y-span) for every non-empty strip of every slice."""
    p = params or TopsParams()
    pts = np.asarray(points, dtype=np.float64)
    c, s = np.cos(p.alpha), np.sin(p.alpha)
    # R_y(-alpha) applied element-wise (no matmul, so no FMA-dependent rounding).
    x = c * pts[:, 0] - s * pts[:, 2]
    z = s * pts[:, 0] + c * pts[:, 2]
    y = pts[:, 1]
    x, y, z = x - x.min(), y - y.min(), z - z.min()
    i = np.floor(z / p.sigma1).astype(np.int64)
    j = np.floor(x / p.sigma2).astype(np.int64)
    n_slices = int(i.max()) + 1
    key = i * (int(j.max()) + 1) + j
    order = np.argsort(key, kind="stable")
    key, ys = key[order], y[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    y_min = np.minimum.reduceat(ys, starts)
    y_max = np.maximum.reduceat(ys, starts)
    cell_i, cell_j = i[order][starts], j[order][starts]
    xq = (cell_j + 1) * p.sigma2
    pairs = np.column_stack([xq, xq + (y_max - y_min)])
    bounds = np.searchsorted(cell_i, np.arange(n_slices + 1))
    return [pairs[bounds[k] : bounds[k + 1]] for k in range(n_slices)]
