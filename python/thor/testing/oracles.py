"""NumPy/SciPy oracles of what the Rust kernels compute, for tests and benchmarks only.

Each function returns what its pipeline counterpart returns (same shapes, dtypes, order,
validation and errors), from plain NumPy/SciPy code: property tests compare the compiled
kernels against them and the benches time both.  Use the pipeline's functions in real work.

- :func:`numpy_diagrams` -- :func:`thor.descriptor.diagrams` (the ``tops-core`` closed form)
- :func:`numpy_voxel_downsample`, :func:`scipy_radius_counts`, :func:`scipy_nearest_within`
  -- the voxel grid and radius outlier removal of :mod:`thor.preprocess`
- :func:`scipy_radius_pairs`, :func:`scipy_pair_sums`, :func:`scipy_offset_moments` -- the
  ball neighbourhoods of :mod:`thor._neighbourhood`
- :func:`hull_candidates_2d`, :func:`numpy_min_area_rectangle` -- :func:`thor.normalize.min_area_rectangle`
- :func:`numpy_extract_instances`, :func:`numpy_occlusion_boundary` -- :mod:`thor.frames`
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, cast

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree

from thor._arrays import Float64Array
from thor.camera import CameraIntrinsics, pixels_to_points, raw_to_metres
from thor.errors import DegenerateCloudError, FrameError
from thor.frames import (
    FrameParams,
    InstanceResult,
    ObjectCloud,
    empty_instance_result,
    frame_arrays,
    no_depth_result,
    requested_instances,
)
from thor.params import TopsParams

__all__ = [
    "hull_candidates_2d",
    "numpy_diagrams",
    "numpy_extract_instances",
    "numpy_min_area_rectangle",
    "numpy_occlusion_boundary",
    "numpy_voxel_downsample",
    "scipy_nearest_within",
    "scipy_offset_moments",
    "scipy_pair_sums",
    "scipy_radius_counts",
    "scipy_radius_pairs",
]

_COV_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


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


_OCTAGON = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [-1.0, 1.0]])


def hull_candidates_2d(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Drop points strictly inside the octagon of the extreme points along x, y, x+y and
    x-y (Akl-Toussaint): they cannot be hull vertices, so the hull is unchanged."""
    proj = pts @ _OCTAGON.T  # (n, 4)
    idx = np.concatenate([proj.argmax(axis=0), proj.argmin(axis=0)])
    # Extremes in angular order: +x, +(x+y), +y, +(y-x), -x, -(x+y), -y, -(y-x).
    ring = pts[idx[[0, 1, 2, 3, 4, 5, 6, 7]]]
    edges = np.roll(ring, -1, axis=0) - ring
    keep_edge = np.abs(edges).sum(axis=1) > 0
    if np.count_nonzero(keep_edge) < 3:
        return pts
    ring, edges = ring[keep_edge], edges[keep_edge]
    # cross(edge, p - start) > 0 for every edge: strictly inside the CCW octagon.
    cross = np.outer(pts[:, 1], edges[:, 0]) - np.outer(pts[:, 0], edges[:, 1])
    cross += ring[:, 0] * edges[:, 1] - ring[:, 1] * edges[:, 0]
    inside = (cross > 0).all(axis=1)
    return pts[~inside]


def numpy_min_area_rectangle(points_2d: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact minimum-area enclosing rectangle of 2-D points.

    Returns ``(axis, sides)``: ``axis`` (2,) is the unit direction of the rectangle's
    longer side (with ``axis[0] >= 0``; ``(0, 1)`` if vertical), ``sides`` (2,) the side
    lengths (longer, shorter).  Every convex-hull edge direction is tried (vectorized).
    Raises :class:`DegenerateCloudError` for collinear input.
    """
    pts = np.asarray(points_2d, dtype=np.float64)
    candidates = hull_candidates_2d(pts) if pts.shape[0] > 64 else pts
    try:
        hull = ConvexHull(candidates)
    except QhullError as exc:
        raise DegenerateCloudError(f"2-D projection of {pts.shape[0]} points is degenerate (collinear): {exc}") from exc
    v = candidates[hull.vertices]  # counter-clockwise
    edges = np.roll(v, -1, axis=0) - v
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    keep = lengths > 0
    u = edges[keep] / lengths[keep, None]  # (m, 2) unit edge directions
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    # Projections of every hull vertex on every edge frame: O(m * h), h ~ 10..300 for
    # object views; edges go in blocks so that a huge hull stays within ~16 MB.
    width = np.empty(u.shape[0])
    height = np.empty(u.shape[0])
    block = max(1, (1 << 20) // v.shape[0])
    for start in range(0, u.shape[0], block):  # one block of edges at a time
        stop = start + block
        pu = u[start:stop] @ v.T
        pn = n[start:stop] @ v.T
        width[start:stop] = pu.max(axis=1) - pu.min(axis=1)
        height[start:stop] = pn.max(axis=1) - pn.min(axis=1)
    best = int(np.argmin(width * height))
    w, h = float(width[best]), float(height[best])
    axis = u[best] if w >= h else n[best]
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    return axis, np.array([max(w, h), min(w, h)])


def numpy_voxel_downsample(
    points: NDArray[np.float64],
    voxel_size: float,
    boundary: NDArray[np.bool_],
    colors: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64] | None]:
    """Open3D's voxel grid on a finite (n, 3) cloud (n >= 1), as
    :func:`thor.preprocess.voxel_downsample`: grid anchored at min - v/2, cell
    ``trunc((p - origin) / v)``, centroids (bincount sums in input order) in lexicographic
    cell order, boundary = any in the voxel, colours averaged."""
    columns = points.T.copy()
    cells = [((c - (c.min() - 0.5 * voxel_size)) / voxel_size).astype(np.int64) for c in columns]
    dims = [int(c.max()) + 1 for c in cells]
    key = (cells[0] * dims[1] + cells[1]) * dims[2] + cells[2]
    order = np.argsort(key)
    sorted_key = key[order]
    new_run = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
    run = np.cumsum(new_run) - 1
    inverse = np.empty(run.size, dtype=np.intp)
    inverse[order] = run
    m = int(run[-1]) + 1
    counts = np.bincount(inverse, minlength=m)
    out = np.empty((m, 3))
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=columns[axis], minlength=m)
    out /= counts[:, None]
    out_flags = np.bincount(inverse, weights=boundary, minlength=m) > 0
    out_cols = None
    if colors is not None:
        out_cols = np.empty((m, 3))
        for axis in range(3):
            out_cols[:, axis] = np.bincount(inverse, weights=colors[:, axis], minlength=m)
        out_cols /= counts[:, None]
    return out, out_flags, out_cols


def scipy_radius_pairs(points: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
    """(P, 2) index pairs of distinct points within ``radius`` (closed ball), each once."""
    return cKDTree(points).query_pairs(radius, output_type="ndarray")


def scipy_radius_counts(points: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
    """Number of other points within ``radius`` (closed ball) of every point (n,)."""
    pairs = scipy_radius_pairs(points, radius)
    return np.bincount(pairs.reshape(-1), minlength=points.shape[0])


def scipy_nearest_within(targets: NDArray[np.float64], queries: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
    """Index of the nearest target strictly within ``radius`` of every query, -1 if none."""
    if targets.shape[0] == 0:
        return np.full(queries.shape[0], -1, dtype=np.intp)
    dist, nearest = cast(
        "tuple[NDArray[np.float64], NDArray[np.intp]]",
        cKDTree(targets).query(queries, k=1, distance_upper_bound=radius, workers=1),
    )
    return np.where(np.isfinite(dist), nearest, -1)


def scipy_pair_sums(pairs: NDArray[np.intp], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sums (n, k) over each point's neighbours of ``weights`` (n, k), for the symmetric
    relation ``pairs`` (P, 2), each pair once: two sparse COO x dense products."""
    n = weights.shape[0]
    ones = np.ones(pairs.shape[0])
    i, j = pairs[:, 0], pairs[:, 1]
    forward = sp.coo_array((ones, (i, j)), shape=(n, n))
    backward = sp.coo_array((ones, (j, i)), shape=(n, n))
    sums: NDArray[np.float64] = np.asarray(forward @ weights) + np.asarray(backward @ weights)
    return sums


def scipy_offset_moments(
    points: NDArray[np.float64], radius: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Neighbour count (n,), ``sum (p_j - p_i)`` (n, 3) and ``sum d_a d_b`` (n, 6) (entries
    xx, xy, xz, yy, yz, zz) over every point's closed-ball neighbours, from neighbour sums
    of ``p`` and ``p p^T`` about the cloud's centroid (relative cancellation error about
    (cloud size / radius)^2 x 1e-16)."""
    pairs = scipy_radius_pairs(points, radius)
    centred = points - points.mean(axis=0)
    w = np.empty((points.shape[0], 9))
    w[:, :3] = centred
    for k, (a, b) in enumerate(_COV_ENTRIES):
        w[:, 3 + k] = centred[:, a] * centred[:, b]
    sums = scipy_pair_sums(pairs, w)
    degree = np.bincount(pairs.reshape(-1), minlength=points.shape[0]).astype(np.float64)
    s1 = sums[:, :3]
    first = s1 - degree[:, None] * centred
    m2 = np.empty((points.shape[0], 6))
    for k, (a, b) in enumerate(_COV_ENTRIES):
        pa, pb = centred[:, a], centred[:, b]
        m2[:, k] = sums[:, 3 + k] - pa * s1[:, b] - pb * s1[:, a] + degree * pa * pb
    return degree, first, m2


# -- Frame extraction ---------------------------------------------------------------------
# Vectorized passes over the label map (instance pixels, a stable argsort by id, the boundary
# pairs where labels change) and a ray-slope back-projection per instance.


def _frame_metres(raw: NDArray[Any], params: FrameParams) -> Float64Array:
    """Raw depth values (any shape) -> metres, NaN where invalid (see FrameParams)."""
    return raw_to_metres(raw, params.depth_unit, params.range_m)


def _frame_is_instance(values: NDArray[Any], background: tuple[int, ...]) -> NDArray[np.bool_]:
    out = np.ones(values.shape, dtype=bool)
    for b in background:  # a handful of background ids, each a vectorized compare
        out &= values != b
    return out


def _frame_boundary_flat(labels: NDArray[Any], depth: NDArray[Any], params: FrameParams) -> NDArray[np.bool_]:
    """Flat (H*W,) occlusion-boundary mask; depth converted only where labels change."""
    h, w = labels.shape
    flat_l = labels.reshape(-1)
    flat_d = depth.reshape(-1)
    out = np.zeros(h * w, dtype=bool)
    # Flat index a and its right (a + 1) / lower (a + w) neighbour where the labels differ;
    # 1-D flatnonzero is several times faster than 2-D nonzero.
    right = np.flatnonzero(flat_l[:-1] != flat_l[1:])
    right = right[(right + 1) % w != 0]  # a pair across a row end is not a neighbour
    down = np.flatnonzero(flat_l[:-w] != flat_l[w:])
    pairs = [(right, right + 1), (down, down + w)]
    margin = params.occlusion_margin
    for a, b in pairs:  # two neighbour directions, each fully vectorized
        la, lb = flat_l[a], flat_l[b]
        both = _frame_is_instance(la, params.background_ids) & _frame_is_instance(lb, params.background_ids)
        a, b = a[both], b[both]
        za, zb = _frame_metres(flat_d[a], params), _frame_metres(flat_d[b], params)
        with np.errstate(invalid="ignore"):  # NaN (invalid) never occludes
            out[a[zb < za - margin]] = True
            out[b[za < zb - margin]] = True
    border = np.zeros((h, w), dtype=bool)
    border[0, :] = border[-1, :] = True
    border[:, 0] = border[:, -1] = True
    border_idx = np.flatnonzero(border)
    out[border_idx[_frame_is_instance(flat_l[border_idx], params.background_ids)]] = True
    return out


def numpy_occlusion_boundary(
    labels: NDArray[Any], depth: NDArray[Any], params: FrameParams = FrameParams()
) -> NDArray[np.bool_]:
    """(H, W) bool: instance pixels on an occlusion boundary (paper Sec. IV-D3; the thor.frames module docstring).

    ``depth`` is raw (converted with ``params``), same shape as ``labels``.
    """
    labels = np.asarray(labels)
    depth = np.asarray(depth)
    if labels.shape != depth.shape or labels.ndim != 2:
        raise FrameError(f"label map shape {labels.shape} and depth image shape {depth.shape} must be equal and 2-D")
    return _frame_boundary_flat(labels, depth, params).reshape(labels.shape)


def numpy_extract_instances(
    depth: NDArray[Any],
    labels: NDArray[Any],
    intrinsics: CameraIntrinsics,
    color: NDArray[Any] | None = None,
    *,
    params: FrameParams = FrameParams(),
    instance_ids: Iterable[int] | None = None,
) -> dict[int, InstanceResult]:
    """NumPy reference of :func:`thor.frames.extract_instances`: same arguments, checks, errors and result.

    Back-projects every instance of a frame (paper Sec. VI-A4) with boundary flags (paper Sec. IV-D3).
    """
    depth, labels, color = frame_arrays(depth, labels, intrinsics, color)

    flat_l = labels.reshape(-1)
    fg = np.flatnonzero(_frame_is_instance(flat_l, params.background_ids))
    lab = flat_l[fg]
    if labels.dtype.itemsize > 2 and lab.size and 0 <= lab.min() and lab.max() < 65536:
        lab = lab.astype(np.uint16)  # stable argsort of <= 16-bit ints is a radix sort
    order = np.argsort(lab, kind="stable")
    fg, lab = fg[order], lab[order]
    # lab is sorted: instance runs start where it changes (np.unique would sort again).
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]]) if lab.size else np.zeros(0, np.intp)
    ids = lab[starts]
    n_pixels = np.diff(np.r_[starts, lab.size])
    z = _frame_metres(depth.reshape(-1)[fg], params)
    boundary = _frame_boundary_flat(labels, depth, params)

    requested = requested_instances(instance_ids, params)
    wanted = [int(i) for i in ids] if requested is None else requested
    where = {int(i): k for k, i in enumerate(ids)}
    flat_color = None
    if color is not None:
        flat_color = color.reshape(-1, 3)

    results: dict[int, InstanceResult] = {}
    for inst in wanted:  # per instance, not per pixel
        k = where.get(inst)
        if k is None:
            results[inst] = empty_instance_result(inst)
            continue
        sl = slice(int(starts[k]), int(starts[k] + n_pixels[k]))
        zk = z[sl]
        valid = np.isfinite(zk)
        n_valid = int(np.count_nonzero(valid))
        if n_valid == 0:
            results[inst] = no_depth_result(inst, int(n_pixels[k]), params)
            continue
        pix = fg[sl][valid]
        cols = None
        if flat_color is not None:
            cols = flat_color[pix].astype(np.float64)
            if color is not None and color.dtype == np.uint8:
                cols /= 255.0
        cloud = ObjectCloud(
            instance_id=inst,
            points=pixels_to_points(pix, zk[valid], intrinsics),
            boundary=boundary[pix],
            pixels=pix,
            colors=cols,
            n_pixels=int(n_pixels[k]),
        )
        results[inst] = InstanceResult(inst, cloud=cloud)
    return results
