"""Small NumPy helpers shared by the pipeline stages."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor.errors import InvalidParameterError

__all__ = ["as_vector3", "col_max", "col_min"]


def col_min(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """Per-column minimum of an (n, k) array, (k,).  Column by column: NumPy's axis-0
    reduction over a narrow (n, 3) array is ~10x slower."""
    return np.array([a[:, j].min() for j in range(a.shape[1])])


def col_max(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """Per-column maximum of an (n, k) array, (k,)."""
    return np.array([a[:, j].max() for j in range(a.shape[1])])


def as_vector3(value: ArrayLike, what: str, name: str) -> NDArray[np.float64]:
    """``value`` as a finite (3,) float64 vector, or :class:`InvalidParameterError`
    naming ``what`` (e.g. "camera_position") of input ``name``."""
    vec = np.asarray(value, dtype=np.float64)
    if vec.shape != (3,) or not np.isfinite(vec).all():
        raise InvalidParameterError(f"{name}: {what} must be 3 finite numbers, got {value!r}")
    return vec
