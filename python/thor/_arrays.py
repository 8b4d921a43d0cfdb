"""Small NumPy helpers shared by the pipeline stages (validation is in :mod:`thor._validate`)."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = ["Float64Array", "col_max", "col_min"]

#: The array type of points, transforms and every other float64 array of the pipeline.
Float64Array = NDArray[np.float64]

_ScalarT = TypeVar("_ScalarT", bound=np.generic)


def col_min(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    """Per-column minimum of an (n, k) array, (k,), computed column by column (docs/decisions.md)."""
    return np.array([a[:, j].min() for j in range(a.shape[1])])


def col_max(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    """Per-column maximum of an (n, k) array, (k,)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])])
