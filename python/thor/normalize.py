"""View normalization (object constancy, paper Sec. IV-A) and mirroring augmentation (Sec. IV-C2).

:func:`normalize_view` maps an object cloud to a canonical pose by one rigid transform
``p' = R p + t`` (``R`` a proper rotation, det +1), built in this order:

1. **PCA box**: principal axes sorted by variance, x the largest and z the smallest axis.
2. **Fine-tuning**: rotate about z so the exact minimum-area rectangle of the x-y projection
   is axis-aligned, longer side along x; then about x likewise for y-z, longer side along y.
3. **Camera below**: rotate pi about x if the camera lies above the box centre along z.
4. **x orientation** (``orient_x``; the paper leaves the sign open): rotate pi about z if
   the centroid lies on the -x side of the box centre; :func:`mirror` covers the signs.
5. **First octant**: translate so min x = min y = min z = 0.

Units are the input's; the camera position and direction and the boundary flags follow every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from thor import _tops
from thor._arrays import Float64Array, col_max, col_min
from thor._validate import as_cloud, as_vector3
from thor.errors import DegenerateCloudError, InvalidCloudError, InvalidParameterError

__all__ = [
    "NormalizedView",
    "normalize_view",
    "mirror",
    "min_area_rectangle",
    "MIN_POINTS",
    "occluded_end_is_low",
]

#: A 3-D box needs at least four non-coplanar points.
MIN_POINTS = 4


@dataclass(frozen=True)
class NormalizedView:
    """A view-normalized object cloud and the transform that produced it.

    - ``points`` (n, 3): normalized points, in the first octant (min corner at 0).
    - ``transform`` (4, 4): homogeneous map from the input frame, ``p' = T @ [p, 1]``
      (a proper rigid motion from :func:`normalize_view`; improper after :func:`mirror`).
    - ``camera_position`` (3,): the camera centre in the normalized frame.
    - ``camera_direction`` (3,): the unit viewing direction in the normalized frame.
    - ``extents`` (3,): box side lengths along x, y, z (input units).
    - ``boundary`` (n,) bool: occlusion-boundary flags, aligned with ``points``.
    """

    points: Float64Array
    transform: Float64Array
    camera_position: Float64Array
    camera_direction: Float64Array
    extents: Float64Array
    boundary: NDArray[np.bool_]

    def __post_init__(self) -> None:
        for name in ("points", "transform", "camera_position", "camera_direction", "extents", "boundary"):
            getattr(self, name).setflags(write=False)

    @property
    def rotation(self) -> Float64Array:
        """The 3x3 linear part of ``transform``."""
        return self.transform[:3, :3]

    @property
    def n_points(self) -> int:
        """Number of points."""
        return int(self.points.shape[0])


def _as_cloud(points: ArrayLike, name: str) -> Float64Array:
    arr = as_cloud(points, name)
    if arr.shape[0] == 0:
        raise InvalidCloudError(f"{name}: the cloud is empty (0 points); a box needs >= {MIN_POINTS}")
    if arr.shape[0] < MIN_POINTS:
        raise DegenerateCloudError(
            f"{name}: {arr.shape[0]} points, but a 3-D box needs at least {MIN_POINTS} "
            "non-coplanar points; the object is too small or too occluded at this voxel size"
        )
    return arr


def min_area_rectangle(points_2d: ArrayLike) -> tuple[Float64Array, Float64Array]:
    """Exact minimum-area enclosing rectangle of 2-D points (n, 2).

    Returns ``(axis, sides)``: ``axis`` (2,) is the unit direction of the rectangle's
    longer side (with ``axis[0] >= 0``; ``(0, 1)`` if vertical), ``sides`` (2,) the side
    lengths (longer, shorter).  A minimum-area enclosing rectangle has a side on an edge of the
    convex hull (Freeman & Shapira 1975), so every hull edge direction is tried, in Rust
    (:func:`thor._tops.min_area_rectangle`; :func:`thor.testing.oracles.numpy_min_area_rectangle` is
    the tests' oracle): no rasterization, no angle convention.  Raises
    :class:`DegenerateCloudError` for collinear input.
    Measurements: docs/decisions.md ("Exact minimum-area rectangles in Rust").
    """
    pts = np.require(points_2d, dtype=np.float64, requirements=("C", "A"))
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InvalidCloudError(f"points_2d must have shape (n, 2), got {pts.shape}")
    axis, sides = _tops.min_area_rectangle(pts)
    return axis, sides


def _spreads(p: Float64Array) -> tuple[Float64Array, Float64Array]:
    """Principal standard deviations (3,) descending, and the eigenvectors (columns,
    ascending variance) of the covariance of ``p`` (n, 3)."""
    centred = p - np.ones(p.shape[0]) @ p / p.shape[0]
    evals, evecs = np.linalg.eigh(centred.T @ centred / p.shape[0])
    return np.sqrt(np.maximum(evals[::-1], 0.0)), evecs


def _raise_if_flat(spread: Float64Array, n: int, flatness_tol: float, name: str) -> None:
    """Raise DegenerateCloudError if principal spreads (descending) show no volume."""
    if spread[0] == 0.0:
        raise DegenerateCloudError(f"{name}: all {n} points coincide; a box needs volume")
    if spread[1] <= flatness_tol * spread[0]:
        raise DegenerateCloudError(
            f"{name}: the {n} points are collinear (principal spreads {spread.tolist()}); "
            "a box needs points off one line"
        )
    if spread[2] <= flatness_tol * spread[0]:
        raise DegenerateCloudError(
            f"{name}: the {n} points are coplanar (principal spreads {spread.tolist()}, "
            f"thickness/size <= flatness_tol={flatness_tol}); a box needs points off one plane"
        )


def _rot_z(c: float, s: float) -> Float64Array:
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(c: float, s: float) -> Float64Array:
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def normalize_view(
    points: ArrayLike,
    camera_position: ArrayLike = (0.0, 0.0, 0.0),
    camera_direction: ArrayLike = (0.0, 0.0, 1.0),
    boundary: ArrayLike | None = None,
    *,
    orient_x: bool = True,
    pca: Literal["hull", "points"] = "hull",
    flatness_tol: float = 1e-6,
    name: str = "cloud",
) -> NormalizedView:
    """View-normalize an object cloud (paper Sec. IV-A); see the module docstring for the steps.

    ``points`` (n, 3) in any frame and unit; the defaults for ``camera_position`` and
    ``camera_direction`` are the camera frame's (origin, +z).  ``boundary`` (n,) bool
    flags are carried along (all False if ``None``).  ``pca``: principal axes of the
    convex-hull vertices (``"hull"``, as Open3D's ``OrientedBoundingBox.create_from_points``,
    insensitive to sampling density) or of all points (``"points"``: no 3-D hull, faster; the
    rectangles are the same either way, as the hull of a projection is the
    projection of the hull).  After step 3 the camera is on the -z side of the box centre (for
    views, whose thinnest axis is the depth direction, below the whole cloud).
    ``flatness_tol``: a cloud whose second (third) principal standard deviation (of its
    convex-hull vertices, or of all points if the hull is flat) is at most this fraction of the
    first is rejected as collinear (coplanar).  ``name`` labels the input in error messages
    (e.g. ``"instance 3"``).
    """
    if pca not in ("hull", "points"):
        raise InvalidParameterError(f"{name}: pca={pca!r} must be 'hull' or 'points'")
    if not (np.isfinite(flatness_tol) and 0.0 < flatness_tol < 1.0):
        raise InvalidParameterError(f"{name}: flatness_tol={flatness_tol!r} must lie in (0, 1)")
    pts = _as_cloud(points, name)
    cam_p = as_vector3(camera_position, "camera_position", name)
    cam_d = as_vector3(camera_direction, "camera_direction", name)
    norm_d = float(np.linalg.norm(cam_d))
    if norm_d == 0.0:
        raise InvalidParameterError(f"{name}: camera_direction is the zero vector")
    cam_d = cam_d / norm_d
    if boundary is None:
        flags = np.zeros(pts.shape[0], dtype=bool)
    else:
        flags = np.asarray(boundary)
        if flags.shape != (pts.shape[0],) or flags.dtype != np.bool_:
            raise InvalidCloudError(
                f"{name}: boundary must be a bool array of shape ({pts.shape[0]},), got {flags.dtype} {flags.shape}"
            )
        flags = flags.copy()

    # 1. PCA, axes sorted by decreasing variance: of the convex-hull vertices (exactly
    # flat input makes Qhull fail; the spreads of all points then say why), or of all
    # points.  ``hv`` holds the points the 2-D rectangles are computed from.
    if pca == "hull":
        try:
            hull_idx = ConvexHull(pts).vertices
        except QhullError as exc:
            _raise_if_flat(_spreads(pts)[0], pts.shape[0], flatness_tol, name)
            raise DegenerateCloudError(
                f"{name}: the 3-D convex hull of {pts.shape[0]} points failed (nearly flat cloud): {exc}"
            ) from exc
        hv = pts[hull_idx]
    else:
        hv = pts
    spread, evecs = _spreads(hv)
    _raise_if_flat(spread, pts.shape[0], flatness_tol, name)
    rot = evecs[:, ::-1].T  # rows: principal axes, largest variance first
    if np.linalg.det(rot) < 0:
        rot[2] = -rot[2]
    hv = hv @ rot.T

    # 2a. About z: align the x-y minimum-area rectangle, longer side on x.
    axis, _ = min_area_rectangle(hv[:, :2])
    rz = _rot_z(float(axis[0]), float(-axis[1]))
    # 2b. About x: align the y-z minimum-area rectangle, longer side on y.
    hv = hv @ rz.T
    axis, _ = min_area_rectangle(hv[:, 1:])
    rx = _rot_x(float(axis[0]), float(-axis[1]))
    rot = rx @ rz @ rot
    hv = hv @ rx.T

    # 3. Camera below the box centre along z: else rotate pi about x.
    lo, hi = col_min(hv), col_max(hv)
    centre = 0.5 * (lo + hi)
    if float(rot[2] @ cam_p) > centre[2]:
        rot = np.diag([1.0, -1.0, -1.0]) @ rot
    # 4. Centroid on the +x side of the box centre: else rotate pi about z.
    out = pts @ rot.T
    if orient_x:
        lo_x, hi_x = out[:, 0].min(), out[:, 0].max()
        if out[:, 0].mean() < 0.5 * (lo_x + hi_x):
            flip = np.diag([-1.0, -1.0, 1.0])
            rot = flip @ rot
            out = out @ flip  # diagonal: flip.T == flip

    # 5. First octant.
    lo = col_min(out)
    out -= lo
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = -lo
    return NormalizedView(
        points=out,
        transform=transform,
        camera_position=rot @ cam_p - lo,
        camera_direction=rot @ cam_d,
        extents=col_max(out),
        boundary=flags,
    )


def mirror(view: NormalizedView, axis: Literal["x", "y", "xy"]) -> NormalizedView:
    """Mirror a normalized view across x, y or both, staying in the first octant.

    Mirroring across x maps ``x -> extent_x - x`` (same for y).  The camera and the
    transform are mirrored too, so the transform is improper (det -1) for ``"x"`` and
    ``"y"``; ``"xy"`` equals a rotation by pi about z.  Boundary flags are unchanged.
    """
    if axis not in ("x", "y", "xy"):
        raise InvalidParameterError(f"mirror axis {axis!r} must be 'x', 'y' or 'xy'")
    sign = np.array([-1.0 if "x" in axis else 1.0, -1.0 if "y" in axis else 1.0, 1.0])
    offset = np.where(sign < 0, view.extents, 0.0)
    m = np.eye(4)
    m[:3, :3] = np.diag(sign)
    m[:3, 3] = offset
    return NormalizedView(
        points=view.points * sign + offset,
        transform=m @ view.transform,
        camera_position=view.camera_position * sign + offset,
        camera_direction=view.camera_direction * sign,
        extents=view.extents.copy(),
        boundary=view.boundary.copy(),
    )


def occluded_end_is_low(view: NormalizedView, end_bin: float = 0.01, end_bins: int = 5) -> bool:
    """True if the low-x end of ``view`` holds more occlusion-boundary points than the
    high-x end: x is binned by ``end_bin`` and each end is its ``end_bins`` outer bins."""
    x = view.points[view.boundary, 0]
    if x.size == 0:
        return False
    top = math.floor(float(view.extents[0]) / end_bin)
    b = np.floor(x / end_bin)
    return int(np.count_nonzero(b < end_bins)) > int(np.count_nonzero(b > top - end_bins))
