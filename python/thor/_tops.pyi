"""Type stub of the Rust extension ``thor._tops`` (crates/thor-py)."""

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "diagrams",
    "diagrams_batch",
    "align",
    "strip_table",
    "persistence0",
    "min_area_rectangle",
    "radius_counts",
    "nearest_within",
    "radius_graph",
    "radius_moments",
    "radius_sums",
    "csr_sums",
    "sym3_eigen",
    "voxel_downsample",
    "extract_instances",
    "occlusion_boundary",
    "MAX_SLICES",
    "MAX_STRIPS",
    "MAX_MAGNITUDE",
    "__version__",
]

__version__: str

#: Most slices a cloud may have after the alpha rotation (1,000); more is a SliceCountError.
MAX_SLICES: int
#: Most strips along x, and sigma2 widths along y, of a cloud (100,000); more is a GridRangeError.
MAX_STRIPS: int
#: Largest coordinate magnitude (and sigma1, sigma2) accepted (1e300); more is an InvalidCloudError.
MAX_MAGNITUDE: float

_Method = Literal["closed_form", "union_find"]

def diagrams(
    points: NDArray[np.float64],
    sigma1: float = 0.1,
    sigma2: float = 0.025,
    alpha: float = ...,
    method: _Method = "closed_form",
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(pairs (m, 2) birth/death, offsets (n_slices + 1,)) of an (n, 3) float64 cloud."""

def diagrams_batch(
    clouds: Sequence[NDArray[np.float64]],
    sigma1: float = 0.1,
    sigma2: float = 0.025,
    alpha: float = ...,
    method: _Method = "closed_form",
) -> list[tuple[NDArray[np.float64], NDArray[np.int64]]]:
    """:func:`diagrams` of many clouds, in parallel, in input order."""

def align(points: NDArray[np.float64], alpha: float = ...) -> NDArray[np.float64]:
    """Rotate by -alpha about y and translate to the first octant: (n, 3) -> (n, 3)."""

def strip_table(
    points: NDArray[np.float64],
    sigma1: float = 0.1,
    sigma2: float = 0.025,
    alpha: float = ...,
) -> tuple[
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.int64],
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.int64],
]:
    """(aligned (n, 3), point (slice, strip) (n, 2), strip (slice, strip) (k, 2), strip point
    counts (k,), origins (x', min y) (k, 2), terminations (x', max y) (k, 2), offsets
    (n_slices + 1,)) of an (n, 3) float64 cloud."""

def persistence0(
    vertex_values: NDArray[np.float64],
    edges: NDArray[np.int64],
    edge_values: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """0-dim persistence (union-find, elder rule): (pairs (k, 2), essential births (c,))."""

def min_area_rectangle(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Minimum-area enclosing rectangle of (n, 2) float64 points: (axis (2,), sides (2,),
    longer first); DegenerateCloudError for collinear input."""
def radius_counts(points: NDArray[np.float64], radius: float, *, name: str = "points") -> NDArray[np.int64]:
    """Number of other points within ``radius`` (closed ball, d2 <= r2) of every point: (n,)."""

def nearest_within(
    targets: NDArray[np.float64], queries: NDArray[np.float64], radius: float
) -> NDArray[np.int64]:
    """Index of the nearest target strictly within ``radius`` of every query (q,), -1 if none;
    equal distances go to the smallest index."""

def radius_graph(
    points: NDArray[np.float64], radius: float, *, name: str = "points"
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(offsets (n + 1,), indices (m,), sum of offsets (n, 3), sum of offset products (n, 6)
    xx, xy, xz, yy, yz, zz) of the closed-ball neighbour graph, self excluded."""

def radius_moments(
    points: NDArray[np.float64], radius: float, *, name: str = "points"
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """(counts (n,), sum of offsets (n, 3), sum of offset products (n, 6)) of the closed-ball
    neighbourhoods, self excluded, without the graph (half stencil)."""

def radius_sums(
    points: NDArray[np.float64], radius: float, weights: NDArray[np.float64], *, name: str = "points"
) -> NDArray[np.float64]:
    """Sums (n, k) over every point's closed-ball neighbours (self excluded) of ``weights``
    (n, k), without the graph (half stencil)."""

def csr_sums(
    offsets: NDArray[np.int64], indices: NDArray[np.int64], weights: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Sums (n, k) over every point's CSR neighbours of ``weights`` (n, k)."""

def voxel_downsample(
    points: NDArray[np.float64],
    voxel_size: float,
    boundary: NDArray[np.bool_] | None = None,
    colors: NDArray[np.float64] | None = None,
    *,
    name: str = "points",
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64] | None]:
    """Open3D's voxel grid, bit-identical to NumPy: (centroids (m, 3), any-in-voxel flags
    (m,), mean colours (m, 3) or None), voxels in lexicographic cell order."""

def sym3_eigen(cov6: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(eigenvalues (n, 3) ascending, unit eigenvectors (n, 3) of the smallest, NaN rows where
    undefined) of symmetric 3x3 matrices given as (n, 6) entries xx, xy, xz, yy, yz, zz."""

def extract_instances(
    depth: NDArray[np.uint16 | np.float32 | np.float64],
    labels: NDArray[np.integer],
    background: NDArray[np.integer],
    color: NDArray[np.uint8 | np.float32 | np.float64] | None = None,
    *,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_unit: float,
    depth_min: float,
    depth_max: float,
    occlusion_margin: float,
) -> tuple[
    NDArray[np.integer],
    NDArray[np.int64],
    list[tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.int64], NDArray[np.float64] | None]],
]:
    """Every non-background instance of a C-contiguous (H, W) frame, sorted by id: (ids (k,)
    of the labels' dtype, labelled pixel counts (k,), per instance (points (n, 3) metres,
    boundary flags (n,), flat pixel indices (n,), colours (n, 3) in [0, 1] or None) of its
    pixels with a valid, finite depth)."""

def occlusion_boundary(
    depth: NDArray[np.uint16 | np.float32 | np.float64],
    labels: NDArray[np.integer],
    background: NDArray[np.integer],
    *,
    depth_unit: float,
    depth_min: float,
    depth_max: float,
    occlusion_margin: float,
) -> NDArray[np.bool_]:
    """(H, W) occlusion-boundary mask of every instance pixel, valid depth or not."""
