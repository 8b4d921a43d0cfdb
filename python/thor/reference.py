"""Straightforward NumPy/SciPy implementations independent of the Rust crates: the oracles
the tests compare the compiled kernels against, and the baselines of the benchmarks.

- :func:`numpy_diagrams`: the TOPS closed form (:func:`thor.descriptor.diagrams` in real
  work; baseline of ``benches/bench_descriptor.py``).
- :func:`numpy_min_area_rectangle`: the exact minimum-area rectangle with Qhull's 2-D
  hull (:func:`thor.normalize.min_area_rectangle` in real work).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from thor.errors import DegenerateCloudError
from thor.params import TopsParams

__all__ = ["numpy_diagrams", "numpy_min_area_rectangle"]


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
