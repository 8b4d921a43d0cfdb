"""The support plane: RANSAC over a subsampled back-projected cloud, then a least-squares refit.

A plane is ``n . p + d = 0`` with ``|n| = 1``, oriented so that the camera (the origin) is on
its positive side: ``height(p) = n . p + d`` is a point's height above the table, and ``d``
the camera's.  Hypotheses are local 3-point samples (:func:`_hypotheses`) scored by inlier
count over the thinned cloud; only planes at most ``max_camera_height_m`` from the camera
(and, with ``up`` given, within ``max_tilt_deg`` of it) qualify, and the largest wins; three
least-squares refits follow.
Measurements: docs/decisions.md ("Support plane: local triples, camera-height limit").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._validate import as_vector3
from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError, SegmentationError
from thor.segment.params import SegmentParams

__all__ = ["Plane", "fit_plane", "height_map", "sample_grid"]


@dataclass(frozen=True)
class Plane:
    """``normal`` (3,) unit vector in the camera frame (OpenCV), ``offset`` metres: the
    camera's height above the plane (> 0); ``inliers``: RANSAC inliers among the sampled points
    (0 for a given plane)."""

    normal: tuple[float, float, float]
    offset: float
    inliers: int = 0

    @classmethod
    def from_coefficients(cls, coefficients: ArrayLike) -> Plane:
        """A plane from ``(a, b, c, d)`` with ``a x + b y + c z + d = 0`` (camera frame, metres),
        normalized and oriented to the camera's side."""
        try:
            co = np.asarray(coefficients, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            co = np.empty(0)
        if co.shape != (4,) or not np.isfinite(co).all():
            raise InvalidParameterError(
                f"plane coefficients {coefficients!r:.80}: must be 4 finite numbers a, b, c, d "
                "(a x + b y + c z + d = 0)"
            )
        n = as_vector3(co[:3], "plane normal (a, b, c)", "plane")
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise InvalidParameterError(f"plane coefficients {co.tolist()}: the normal (a, b, c) is zero")
        n, d = n / norm, float(co[3]) / norm
        if d < 0:
            n, d = -n, -d
        if d == 0:
            raise InvalidParameterError(
                f"plane coefficients {co.tolist()}: the plane passes through the camera; a support plane "
                "is seen from one side"
            )
        return cls((float(n[0]), float(n[1]), float(n[2])), d)

    def coefficients(self) -> list[float]:
        """``[a, b, c, d]`` (camera frame, metres)."""
        return [*self.normal, self.offset]


def sample_grid(shape: tuple[int, ...], params: SegmentParams) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The sampled pixels ``(rows, cols)``, each (gh, gw): one pixel per ``plane_stride`` x
    ``plane_stride`` cell of the image, at a random place in its cell (a fixed seed from
    ``random_state``: the same pixels every time).  A plain stride samples one phase of the
    image only, so a pattern of that period -- a checkerboard of invalid depth -- could leave
    no sampled pixel with a depth; a jittered grid keeps the grid's spread and locality."""
    s = params.plane_stride
    h, w = shape
    rng = np.random.default_rng([params.random_state, 1])  # a stream of its own: RANSAC's is unchanged
    gh, gw = -(-h // s), -(-w // s)
    rows = np.minimum(np.arange(gh)[:, None] * s + rng.integers(0, s, size=(gh, gw)), h - 1)
    cols = np.minimum(np.arange(gw)[None, :] * s + rng.integers(0, s, size=(gh, gw)), w - 1)
    return rows.astype(np.intp), cols.astype(np.intp)


def _sample_cloud(
    z: NDArray[np.float32], intrinsics: CameraIntrinsics, params: SegmentParams
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The sampled pixel grid's points (gh, gw, 3) (:func:`sample_grid`), NaN where the depth
    is invalid, and the valid ones (n, 3) thinned evenly to at most ``plane_points``."""
    rows, cols = sample_grid(z.shape, params)
    zs = z[rows, cols].astype(np.float64)
    xs = (cols - intrinsics.cx) / intrinsics.fx * zs
    ys = (rows - intrinsics.cy) / intrinsics.fy * zs
    grid = np.stack([xs, ys, zs], axis=-1)
    pts = grid[np.isfinite(zs)]
    if pts.shape[0] > params.plane_points:  # an even thinning keeps the grid's spread
        keep = np.linspace(0, pts.shape[0] - 1, params.plane_points).astype(np.intp)
        pts = pts[keep]
    return grid, pts


#: Half-width (grid cells) of the window the 2nd and 3rd point of a hypothesis come from.
_LOCAL = 10


def _hypotheses(grid: NDArray[np.float64], rng: np.random.Generator, k: int) -> NDArray[np.float64]:
    """``k`` 3-point samples (k, 3, 3): a random valid grid point and two more within
    ``_LOCAL`` cells of it.  Local samples lie on one surface far more often than three points
    drawn over the whole frame: a side table holding 8 % of the points is hit by a global
    triple with probability 5e-4, by a local one with about its share of first points."""
    gh, gw = grid.shape[:2]
    valid = np.flatnonzero(np.isfinite(grid[..., 2]).reshape(-1))
    first = valid[rng.integers(0, valid.size, size=k)]
    r, c = first // gw, first % gw
    dr = rng.integers(-_LOCAL, _LOCAL + 1, size=(k, 2))
    dc = rng.integers(-_LOCAL, _LOCAL + 1, size=(k, 2))
    rr = np.clip(r[:, None] + dr, 0, gh - 1)
    cc = np.clip(c[:, None] + dc, 0, gw - 1)
    return np.stack([grid[r, c], grid[rr[:, 0], cc[:, 0]], grid[rr[:, 1], cc[:, 1]]], axis=1)


def fit_plane(z: NDArray[np.float32], intrinsics: CameraIntrinsics, params: SegmentParams) -> Plane:
    """The support plane of depth ``z`` (H, W) metres, NaN where invalid (module docstring).

    Raises :class:`~thor.errors.SegmentationError` when too few pixels have depth or no plane
    holds ``plane_min_inliers`` of the sampled points."""
    grid, pts = _sample_cloud(z, intrinsics, params)
    n = pts.shape[0]
    if n < 10:
        raise SegmentationError(
            f"depth frame: only {n} sampled pixels have a valid depth in {params.depth_range} m "
            f"(depth_unit {params.depth_unit} m); check the depth unit and range, or pass the labels"
        )
    rng = np.random.default_rng(params.random_state)
    tri = _hypotheses(grid, rng, params.plane_iterations)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    with np.errstate(invalid="ignore"):
        ok = norms > 1e-9  # NaN (a point without depth) and collinear triples are no plane
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    if params.up is not None:
        up = np.asarray(params.up) / np.linalg.norm(params.up)
        cos = np.abs(normals @ up)
        tilt_ok = cos >= math.cos(math.radians(params.max_tilt_deg))
        normals, offsets = normals[tilt_ok], offsets[tilt_ok]
    if params.max_camera_height_m is not None:
        near = np.abs(offsets) <= params.max_camera_height_m
        normals, offsets = normals[near], offsets[near]
    if normals.shape[0] == 0:
        raise SegmentationError(
            f"depth frame: none of {params.plane_iterations} RANSAC planes is within {params.max_tilt_deg} degrees "
            f"of up = {params.up} and at most max_camera_height_m = {params.max_camera_height_m} m from the camera; "
            "raise max_tilt_deg, max_camera_height_m or plane_iterations, set up=None, or give the plane"
        )
    # (hypotheses, points) distances in float32: half the memory traffic, 0.1 mm resolution at 2 m.
    dist = np.abs(normals.astype(np.float32) @ pts.T.astype(np.float32) + offsets.astype(np.float32)[:, None])
    counts = np.count_nonzero(dist < params.plane_threshold_m, axis=1)
    best = int(np.argmax(counts))
    inl = pts[dist[best] < params.plane_threshold_m]
    # Least-squares refits (smallest principal direction of the inliers), each re-scored with the
    # threshold; a tilted hypothesis's slab also holds the lowest centimetre of the objects, the
    # refit does not (measured: 0.6 degrees and 5 mm off, 9 mm of height error at 1.6 m, before).
    normal, offset = normals[best], float(offsets[best])
    for _ in range(3):
        centre = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
        if params.up is not None and abs(float(vt[2] @ up)) < math.cos(math.radians(params.max_tilt_deg)):
            break  # the refit tilted out of the allowed cone: keep what we have
        normal, offset = vt[2], -float(vt[2] @ centre)
        refit = np.abs(pts @ normal + offset) < params.plane_threshold_m
        if np.count_nonzero(refit) < 3:
            break
        inl = pts[refit]
    n_in = int(np.count_nonzero(np.abs(pts @ normal + offset) < params.plane_threshold_m))
    if n_in < params.plane_min_inliers * n:
        raise SegmentationError(
            f"depth frame: the best support plane holds {n_in} of {n} sampled points "
            f"(< plane_min_inliers {params.plane_min_inliers}); is a table in view? raise plane_threshold_m "
            "or lower plane_min_inliers, or give the plane"
        )
    if offset < 0:
        normal, offset = -normal, -offset
    return Plane((float(normal[0]), float(normal[1]), float(normal[2])), float(offset), n_in)


def height_map(z: NDArray[np.float32], intrinsics: CameraIntrinsics, plane: Plane) -> NDArray[np.float32]:
    """(H, W) float32 height of every pixel's point above ``plane`` (metres; NaN where ``z`` is).

    ``height = z * (n . ray) + d`` with one ray per pixel, without building the cloud."""
    nx, ny, nz = plane.normal
    col = ((np.arange(z.shape[1]) - intrinsics.cx) / intrinsics.fx * nx).astype(np.float32)
    row = ((np.arange(z.shape[0]) - intrinsics.cy) / intrinsics.fy * ny + nz).astype(np.float32)
    out: NDArray[Any] = z * (row[:, None] + col[None, :])
    out += np.float32(plane.offset)
    return out
