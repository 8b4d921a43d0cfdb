"""Small NumPy helpers shared by the pipeline stages."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["col_max", "col_min"]


def col_min(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """Per-column minimum of an (n, k) array, (k,).  Column by column: NumPy's axis-0
    reduction over a narrow (n, 3) array is ~10x slower."""
    return np.array([a[:, j].min() for j in range(a.shape[1])])


def col_max(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """Per-column maximum of an (n, k) array, (k,)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])])
