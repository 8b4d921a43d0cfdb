"""Cloud preprocessing that keeps per-point occlusion-boundary flags (paper Sec. VI-A4, IV-D3).

Steps (:func:`preprocess_cloud`): voxel downsampling and radius outlier removal (paper
Sec. VI-A4), then (not in the paper, off unless ``component_radius`` is set) dropping small
pieces disconnected from the object (:func:`main_components`: mask bleed onto the background,
flying-pixel islands), then scaling by σs (Sec. IV-D; the paper does not state the order, the
authors' reference code scales last).  Units: metres in, metres x σs out.

Boundary flags (``bool`` per point) survive every step: a voxel's point is a boundary point
if any point in the voxel was (:func:`voxel_downsample`); boundary points are filtered like
any other by :func:`remove_radius_outliers` (flying pixels gather at occlusion edges), but a
removed one hands its flag to the nearest kept point within ``radius``, so the boundary is
never lost where the object survives.  :func:`scale_aware_outlier_params` derives the outlier
parameters from the voxel size.
Measurements: docs/decisions.md ("Preprocessing kernels in Rust", "Scale-aware
outlier removal").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor import _tops
from thor._arrays import Float64Array
from thor._validate import check_int, check_number
from thor.errors import InvalidCloudError, InvalidParameterError

__all__ = [
    "PreprocessParams",
    "PreprocessedCloud",
    "REAL_SENSOR",
    "REFERENCE_REAL_SENSOR",
    "SYNTHETIC",
    "preprocess_cloud",
    "remove_radius_outliers",
    "scale_aware_outlier_params",
    "main_components",
    "voxel_downsample",
]

BoolArray = NDArray[np.bool_]

#: Outlier radius in voxel sizes, and the fraction of a voxelized surface's neighbour
#: count within it that a point needs (1.5 cm, 30 neighbours at 3 mm: the values that kept
#: objects intact in this project's measurements).
_RADIUS_VOXELS = 5.0
_DENSITY_FRACTION = 30.0 / (math.pi * _RADIUS_VOXELS**2)
#: The link radius of :func:`main_components` in voxel sizes (9 mm at 3 mm voxels: wider than a
#: voxelized surface's gaps, narrower than the step to a background a centimetre behind).
COMPONENT_VOXELS = 3.0


def scale_aware_outlier_params(voxel_size: float) -> tuple[float, int]:
    """``(radius, min_neighbours)`` for radius outlier removal after a voxel grid (metres).

    After a voxel grid of size v a surface holds about ``pi (r / v)^2`` points within r, so
    ``radius = 5 v`` and ``min_neighbours = round(0.382 * pi * 5^2) = 30`` (~38 % of that
    density; 1.5 cm and 30 for v = 3 mm): the neighbour count a surface sampled at voxel spacing
    reaches is independent of the voxel size once the radius scales with it.  The 220 neighbours
    within 5 cm of paper Sec. VI-A4 assume dense, not voxelized, clouds.  Raises
    :class:`InvalidParameterError` for a voxel size that is not finite and > 0.
    """
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise InvalidParameterError(f"voxel_size={voxel_size!r} must be a finite number > 0 (metres)")
    return (_RADIUS_VOXELS * voxel_size, round(_DENSITY_FRACTION * math.pi * _RADIUS_VOXELS**2))


@dataclass(frozen=True)
class PreprocessParams:
    """Preprocessing of one object cloud in metres; ``None`` skips a step.

    - ``voxel_size``: voxel edge (m) for downsampling, or ``None``.
    - ``outlier_radius`` (m) and ``outlier_min_neighbours`` (count of other points
      within the radius): radius outlier removal, or ``outlier_radius=None``.
    - ``sigma_s``: scale applied last (the paper's σs, 2.5, Sec. VI-A2); 1.0 keeps metres.
    - ``component_radius`` (m) and ``min_component_fraction``: after outlier removal keep
      only the pieces of the cloud (points linked within the radius) holding at least that
      fraction of the largest piece's points (:func:`main_components`), or
      ``component_radius=None`` (the paper's steps).
    """

    voxel_size: float | None
    outlier_radius: float | None
    outlier_min_neighbours: int
    sigma_s: float = 2.5
    component_radius: float | None = None
    min_component_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.voxel_size is not None:
            check_number("PreprocessParams", "voxel_size", self.voxel_size, lo=0, lo_open=True, unit="metres, or None")
        if self.outlier_radius is not None:
            check_number(
                "PreprocessParams", "outlier_radius", self.outlier_radius, lo=0, lo_open=True, unit="metres, or None"
            )
            check_int(
                "PreprocessParams",
                "outlier_min_neighbours",
                self.outlier_min_neighbours,
                lo=1,
                what="other points within outlier_radius",
            )
            if self.voxel_size is not None and self.outlier_radius < self.voxel_size:
                raise InvalidParameterError(
                    f"outlier_radius={self.outlier_radius} m is smaller than voxel_size="
                    f"{self.voxel_size} m, so every point would be isolated; use "
                    "scale_aware_outlier_params(voxel_size)"
                )
        check_number("PreprocessParams", "sigma_s", self.sigma_s, lo=0, lo_open=True)
        if self.component_radius is not None:
            check_number(
                "PreprocessParams",
                "component_radius",
                self.component_radius,
                lo=0,
                lo_open=True,
                unit="metres, or None",
            )
        check_number("PreprocessParams", "min_component_fraction", self.min_component_fraction, lo=0, hi=1)


#: Real sensors (steps of paper Sec. VI-A4): 3 mm voxels (the authors' reference code's; the
#: paper prints 0.03), scale-aware outlier removal (30 within 1.5 cm), and the pieces linked
#: within 9 mm that hold >= 20 % of the largest one's points (docs/decisions.md, "Mask bleed:
#: keep the object's main pieces").
REAL_SENSOR = PreprocessParams(
    voxel_size=0.003,
    outlier_radius=scale_aware_outlier_params(0.003)[0],
    outlier_min_neighbours=scale_aware_outlier_params(0.003)[1],
    sigma_s=2.5,
    component_radius=COMPONENT_VOXELS * 0.003,
)
#: The authors' reference for UW-IS (3 mm voxels, 220 neighbours within 5 cm).
REFERENCE_REAL_SENSOR = PreprocessParams(voxel_size=0.003, outlier_radius=0.05, outlier_min_neighbours=220, sigma_s=2.5)
#: Synthetic training clouds: 4 mm voxels (the authors' reference code's 0.01 in scaled
#: units), no outlier removal.
SYNTHETIC = PreprocessParams(voxel_size=0.004, outlier_radius=None, outlier_min_neighbours=1, sigma_s=2.5)


@dataclass(frozen=True)
class PreprocessedCloud:
    """A preprocessed cloud: ``points`` (n, 3) in metres x ``sigma_s``, ``boundary`` (n,)
    bool, ``colors`` (n, 3) or ``None``, and the point counts after each step
    (``n_input``, ``n_voxel``, ``n_inliers``)."""

    points: Float64Array
    boundary: BoolArray
    colors: Float64Array | None
    sigma_s: float
    n_input: int
    n_voxel: int
    n_inliers: int


def _check(
    points: ArrayLike, boundary: ArrayLike | None, colors: ArrayLike | None, name: str
) -> tuple[Float64Array, BoolArray, Float64Array | None]:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidCloudError(f"{name}: points must have shape (n, 3), got {pts.shape}")
    pts = np.require(pts, dtype=np.float64, requirements=("C", "A"))
    if not np.isfinite(pts).all():
        raise InvalidCloudError(f"{name}: points hold NaN/inf; drop invalid depth first")
    n = pts.shape[0]
    if boundary is None:
        flags = np.zeros(n, dtype=bool)
    else:
        flags = np.asarray(boundary)
        if flags.shape != (n,) or flags.dtype != np.bool_:
            raise InvalidCloudError(f"{name}: boundary must be bool of shape ({n},), got {flags.dtype} {flags.shape}")
    cols = None
    if colors is not None:
        cols = np.asarray(colors, dtype=np.float64)
        if cols.shape != (n, 3):
            raise InvalidCloudError(f"{name}: colors must have shape ({n}, 3), got {cols.shape}")
    return pts, flags, cols


def voxel_downsample(
    points: ArrayLike,
    voxel_size: float,
    boundary: ArrayLike | None = None,
    colors: ArrayLike | None = None,
    *,
    name: str = "cloud",
) -> tuple[Float64Array, BoolArray, Float64Array | None]:
    """Voxel-grid downsampling keeping boundary flags (any-in-voxel rule).

    ``points`` (n, 3) and ``voxel_size`` in the same unit.  Each occupied voxel yields one
    point, the centroid of its points (colours averaged), flagged as boundary if *any* of its
    points was.  The grid is Open3D's, anchored at the cloud's minimum corner minus half a
    voxel, so the output equals ``voxel_down_sample`` point for point; the Rust kernel sums each
    voxel in input order, bit-identical to :func:`thor.testing.oracles.numpy_voxel_downsample`.
    Returns ``(points (m, 3) centroids, boundary (m,), colors (m, 3) | None)``, voxels in
    lexicographic order.
    """
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise InvalidParameterError(f"{name}: voxel_size={voxel_size!r} must be > 0")
    pts, flags, cols = _check(points, boundary, colors, name)
    return _tops.voxel_downsample(pts, voxel_size, flags, cols, name=name)


def _outliers(
    pts: Float64Array, radius: float, min_neighbours: int, flags: BoolArray, transfer_boundary: bool, name: str
) -> tuple[NDArray[np.intp], BoolArray]:
    """:func:`remove_radius_outliers` on arrays already checked by :func:`_check`."""
    if pts.shape[0] == 0:
        return np.zeros(0, dtype=np.intp), flags
    counts = _tops.radius_counts(pts, radius, name=name)
    keep = counts >= min_neighbours  # counts exclude the point itself
    kept = np.flatnonzero(keep)
    out_flags = flags[kept].copy()
    lost = np.flatnonzero(flags & ~keep)
    if transfer_boundary and lost.size and kept.size:
        nearest = _tops.nearest_within(pts[kept], pts[lost], radius)
        out_flags[nearest[nearest >= 0]] = True
    return kept, out_flags


def remove_radius_outliers(
    points: ArrayLike,
    radius: float,
    min_neighbours: int,
    boundary: ArrayLike | None = None,
    *,
    transfer_boundary: bool = True,
    name: str = "cloud",
) -> tuple[NDArray[np.intp], BoolArray]:
    """Radius outlier removal keeping the boundary.

    Keeps points with at least ``min_neighbours`` other points within ``radius`` (same unit as
    ``points``; closed ball, Open3D's ``nb_points``: the kept set equals
    ``remove_radius_outlier``'s).  Returns ``(kept, boundary)``: the kept indices (increasing)
    and the boundary flags of the kept points; with ``transfer_boundary`` a removed boundary
    point flags its nearest kept point strictly within ``radius`` (open ball, as
    ``cKDTree.query(distance_upper_bound=radius)``; equally near points go to the smallest index).
    """
    if not (math.isfinite(radius) and radius > 0):
        raise InvalidParameterError(f"{name}: outlier radius={radius!r} must be > 0")
    if isinstance(min_neighbours, bool) or not isinstance(min_neighbours, int) or min_neighbours < 1:
        raise InvalidParameterError(f"{name}: min_neighbours={min_neighbours!r} must be an int >= 1")
    pts, flags, _ = _check(points, boundary, None, name)
    return _outliers(pts, radius, min_neighbours, flags, transfer_boundary, name)


def main_components(points: ArrayLike, radius: float, min_fraction: float, *, name: str = "cloud") -> NDArray[np.intp]:
    """Indices (increasing) of the points in the main pieces of a cloud.

    Points closer than ``radius`` (same unit as ``points``) are linked; a piece (connected
    component) is kept when it holds at least ``min_fraction`` of the largest piece's points,
    so the largest always is.  What it drops: mask bleed onto a surface behind the object and
    islands of flying pixels, each separated from the object by more than ``radius``.  Boundary
    flags of dropped points are lost with them (no kept point is within ``radius``).  Raises
    :class:`InvalidParameterError` for a radius that is not > 0 or a fraction outside [0, 1].
    """
    if not (math.isfinite(radius) and radius > 0):
        raise InvalidParameterError(f"{name}: component radius={radius!r} must be > 0")
    if not (0 <= min_fraction <= 1):
        raise InvalidParameterError(f"{name}: min_fraction={min_fraction!r} must be in [0, 1]")
    pts, _, _ = _check(points, None, None, name)
    n = pts.shape[0]
    if n < 2:
        return np.arange(n, dtype=np.intp)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, piece = connected_components(graph, directed=False)
    sizes = np.bincount(piece)
    return np.flatnonzero(sizes[piece] >= min_fraction * sizes.max()).astype(np.intp)


def preprocess_cloud(
    points: ArrayLike,
    params: PreprocessParams,
    boundary: ArrayLike | None = None,
    colors: ArrayLike | None = None,
    *,
    name: str = "cloud",
) -> PreprocessedCloud:
    """Voxel downsampling, radius outlier removal, the main pieces (with ``component_radius``),
    then scaling by σs (paper Sec. VI-A4, IV-D).

    ``points`` (n, 3) metres.  The scale is about the frame's origin, so a cloud in the
    camera frame keeps the camera at the origin.  Raises :class:`InvalidCloudError` for
    an empty input or when outlier removal removes every point.  The input is checked once
    here, not again by each step.
    """
    pts, flags, cols = _check(points, boundary, colors, name)
    n_input = pts.shape[0]
    if n_input == 0:
        raise InvalidCloudError(f"{name}: the cloud is empty (0 points); nothing to preprocess")
    if params.voxel_size is not None:  # PreprocessParams validated the sizes
        pts, flags, cols = _tops.voxel_downsample(pts, params.voxel_size, flags, cols, name=name)
    n_voxel = pts.shape[0]
    if params.outlier_radius is not None:
        kept, flags = _outliers(pts, params.outlier_radius, params.outlier_min_neighbours, flags, True, name)
        if kept.size == 0:
            raise InvalidCloudError(
                f"{name}: radius outlier removal (>= {params.outlier_min_neighbours} neighbours "
                f"within {params.outlier_radius} m) removed all {n_voxel} points; the object "
                "is too small or sparse for these parameters (see scale_aware_outlier_params)"
            )
        pts = pts[kept]
        cols = None if cols is None else cols[kept]
    if params.component_radius is not None:
        kept = main_components(pts, params.component_radius, params.min_component_fraction, name=name)
        pts, flags = pts[kept], flags[kept]
        cols = None if cols is None else cols[kept]
    return PreprocessedCloud(
        points=pts * params.sigma_s,
        boundary=flags,
        colors=cols,
        sigma_s=params.sigma_s,
        n_input=n_input,
        n_voxel=n_voxel,
        n_inliers=pts.shape[0],
    )
