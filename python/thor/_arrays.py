"""Small NumPy helpers shared by the pipeline stages."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor.errors import InvalidCloudError, InvalidParameterError

__all__ = ["as_cloud", "as_vector3", "col_max", "col_min"]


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


def as_cloud(points: ArrayLike, name: str) -> NDArray[np.float64]:
    """``points`` as a C-contiguous, finite (n, 3) float64 array, or
    :class:`InvalidCloudError` naming input ``name`` (wrong shape or dtype, NaN/inf)."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidCloudError(f"{name}: points must have shape (n, 3), got {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InvalidCloudError(f"{name}: points dtype {arr.dtype} is not numeric")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr).all(axis=1)).sum())
        raise InvalidCloudError(f"{name}: {bad} of {arr.shape[0]} points hold NaN/inf; drop invalid depth first")
    return arr
