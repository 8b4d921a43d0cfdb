"""Point curvature and the curvature flow of a view's box-face surfaces (paper Sec. IV-D1, Eqs. (6)-(8)).

- **Curvature** of a point: ``C = lambda_min / (lambda_1 + lambda_2 + lambda_3)`` of the
  covariance of its ball neighbourhood (:mod:`thor._neighbourhood`, shared with
  :mod:`thor.faces`); 0 on a plane, at most 1/3 (:func:`point_curvatures`).
- **Gradient** of C: the least-squares plane of ``C(q) - C(p)`` over the neighbours q, in
  the point's tangent plane (:func:`curvature_gradients`).
- **Flow** of a point on a face whose box normal is along axis ``n``: the paper's
  curvature-constancy constraint ``dC/dn = -(dC/du * du/dn + dC/dv * dv/dn)``, for a
  displacement along the point's surface normal (:func:`curvature_flow`).
- A **surface's flow**: the interquartile range of ``|flow|`` over the points assigned to
  the face (:func:`surface_flows`).

Units: C is unitless; gradients and flows are per cloud unit (scaled units).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from thor._arrays import Float64Array
from thor._neighbourhood import (
    LocalGeometry,
    checked_local_geometry,
    moment_weights,
    neighbour_sums,
    second_moments,
    tangent_basis,
)
from thor._validate import as_cloud, check_int, check_number
from thor.errors import InvalidParameterError
from thor.faces import FaceAnalysis, FaceParams
from thor.normalize import NormalizedView

__all__ = [
    "FlowParams",
    "curvature_flow",
    "curvature_gradients",
    "point_curvature",
    "point_curvatures",
    "surface_flows",
]


@dataclass(frozen=True)
class FlowParams:
    """Parameters of the curvature flow.

    - ``ridge``: Tikhonov term of the 2x2 gradient fit, as a fraction of the normal
      matrix's trace (1e-9; only matters for nearly collinear neighbourhoods).
    - ``min_face_points``: a face with fewer points of finite flow has flow NaN (3).
    """

    ridge: float = 1e-9
    min_face_points: int = 3

    def __post_init__(self) -> None:
        check_number("FlowParams", "ridge", self.ridge, lo=0)
        check_int("FlowParams", "min_face_points", self.min_face_points, lo=1)


def point_curvature(eigenvalues: ArrayLike) -> Float64Array:
    """Curvature (n,) from covariance eigenvalues (n, 3) in **any** order (they are sorted here).

    ``C = min / sum``; NaN where the sum is not positive (a single point or coincident
    points: no neighbourhood shape).  Tiny negative eigenvalues (rounding) count as 0.
    """
    lam = np.asarray(eigenvalues, dtype=np.float64)
    if lam.ndim != 2 or lam.shape[1] != 3:
        raise InvalidParameterError(f"eigenvalues must have shape (n, 3), got {lam.shape}")
    lam = np.clip(np.sort(lam, axis=1), 0.0, None)
    total = lam.sum(axis=1)
    out = np.full(lam.shape[0], np.nan)
    ok = total > 0.0
    out[ok] = lam[ok, 0] / total[ok]
    return out


def point_curvatures(
    points: ArrayLike,
    radius: float = 0.025,
    min_neighbours: int = 6,
    *,
    name: str = "cloud",
) -> Float64Array:
    """Curvature (n,) of every point of ``points`` (n, 3) from its ball neighbourhood.

    NaN for points without a valid neighbourhood (fewer than ``min_neighbours`` points
    within ``radius``, or collinear ones).
    """
    FaceParams(radius=radius, min_neighbours=min_neighbours)
    pts = as_cloud(points, name)
    geo = checked_local_geometry(pts, np.zeros(3), radius, min_neighbours, name)
    return _curvature(geo)


def _curvature(geo: LocalGeometry) -> Float64Array:
    c = point_curvature(geo.eigenvalues)
    c[~geo.valid] = np.nan
    return c


def curvature_gradients(
    geometry: LocalGeometry, curvature: ArrayLike, params: FlowParams = FlowParams()
) -> Float64Array:
    """Tangent-plane gradient (n, 3) of ``curvature`` (n,) over the ball neighbourhoods.

    The least-squares plane ``C(q) - C(p) = g . (q - p)`` over the neighbours q, solved in the
    point's tangent plane (two unknowns: the normal component of a surface-sampled gradient is
    not determined by the data and is 0 by construction).  The 2x2 normal equations get a ridge
    of ``params.ridge`` x their trace, so a neighbourhood of nearly collinear offsets stays
    finite.  Neighbours with NaN curvature are left out; NaN rows for points with a NaN
    curvature or normal, or no neighbour left.
    """
    n = geometry.n_points
    c = np.asarray(curvature, dtype=np.float64)
    if c.shape != (n,):
        raise InvalidParameterError(f"curvature must have shape ({n},), got {c.shape}")
    nrm = geometry.normals
    ok_pt = np.isfinite(c) & np.isfinite(nrm).all(axis=1)
    # Per point i, over its neighbours j with a finite curvature: M = sum d d^T and
    # r = sum d dC with d = p_j - p_i, dC = C_j - C_i, from neighbour sums of per-point
    # products (C taken about its mean, p about the cloud centre, to limit cancellation).
    p = geometry.centred
    w = np.zeros((n, 14))
    w[ok_pt, :9] = moment_weights(p[ok_pt])
    cc = np.where(ok_pt, c - (c[ok_pt].mean() if ok_pt.any() else 0.0), 0.0)
    w[:, 9] = cc
    w[:, 10:13] = p * cc[:, None]
    w[:, 13] = ok_pt
    sums = neighbour_sums(geometry, w)
    degree = sums[:, 13]
    first, m6 = second_moments(p, sums[:, :9], degree)
    # sum_j (p_j - p_i)(C_j - C_i) = S(pC) - C_i S(p) - p_i S(C) + deg C_i p_i
    #                             = S(pC) - p_i S(C) - C_i first, first = S(p) - deg p_i.
    r = sums[:, 10:13] - p * sums[:, 9:10] - cc[:, None] * first
    safe_n = np.where(ok_pt[:, None], nrm, np.array([0.0, 0.0, 1.0]))
    t1, t2 = tangent_basis(safe_n)
    mt1, mt2 = _sym_apply(m6, t1), _sym_apply(m6, t2)
    maa = np.einsum("ij,ij->i", t1, mt1)
    mab = np.einsum("ij,ij->i", t1, mt2)
    mbb = np.einsum("ij,ij->i", t2, mt2)
    ra = np.einsum("ij,ij->i", t1, r)
    rb = np.einsum("ij,ij->i", t2, r)
    reg = params.ridge * (maa + mbb)
    maa, mbb = maa + reg, mbb + reg
    det = maa * mbb - mab * mab
    good = ok_pt & (det > 0.0)
    safe_det = np.where(good, det, 1.0)
    ga = (mbb * ra - mab * rb) / safe_det
    gb = (maa * rb - mab * ra) / safe_det
    grad: Float64Array = ga[:, None] * t1 + gb[:, None] * t2
    grad[~good] = np.nan
    return grad


def _sym_apply(m6: Float64Array, vec: Float64Array) -> Float64Array:
    """Symmetric matrices (n, 6 entries) times vectors (n, 3)."""
    x, y, z = vec[:, 0], vec[:, 1], vec[:, 2]
    return np.stack(
        [
            m6[:, 0] * x + m6[:, 1] * y + m6[:, 2] * z,
            m6[:, 1] * x + m6[:, 3] * y + m6[:, 4] * z,
            m6[:, 2] * x + m6[:, 4] * y + m6[:, 5] * z,
        ],
        axis=1,
    )


def curvature_flow(gradients: ArrayLike, normals: ArrayLike, axis: int) -> Float64Array:
    """Per-point flow (n,) for a face whose box normal is along ``axis`` (0, 1, 2).

    With the face's in-plane axes u, v and the point's surface normal N::

        dC/dn = -(dC/du * du/dn + dC/dv * dv/dn) = -(g_u N_u + g_v N_v) / N_n

    ``(du, dv, dn)`` is a displacement along N: a neighbourhood's curvature is a property of the
    surface, so C is constant when the surface point moves along its normal (the analogue of
    brightness constancy along the motion), hence ``du/dn = N_u / N_n`` and ``dv/dn = N_v / N_n``,
    the surface's tilt against the face plane.  A point belongs to the face of the largest
    ``|N_a|``, so ``|N_n| >= 1/sqrt(3)`` and ``|du/dn|, |dv/dn| <= 1``: no epsilon is needed.
    (With a tangent gradient this flow equals the gradient's component along n.)  NaN where the
    gradient or normal is NaN or ``N_n`` is 0 (a point of another face: its normal lies in the
    face plane).
    """
    g = np.asarray(gradients, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or nrm.shape != g.shape:
        raise InvalidParameterError(f"gradients and normals must both have shape (n, 3), got {g.shape} and {nrm.shape}")
    if axis not in (0, 1, 2):
        raise InvalidParameterError(f"axis={axis!r} must be 0, 1 or 2 (x, y, z)")
    u, v = [k for k in range(3) if k != axis]
    nn = nrm[:, axis]
    with np.errstate(divide="ignore", invalid="ignore"):
        flow = -(g[:, u] * nrm[:, u] + g[:, v] * nrm[:, v]) / nn
    flow[~np.isfinite(flow)] = np.nan
    return flow


def surface_flows(view: NormalizedView, analysis: FaceAnalysis, params: FlowParams = FlowParams()) -> Float64Array:
    """Overall curvature flow (3,) of the chosen faces' surfaces, by axis x, y, z.

    The interquartile range (NumPy's linear percentiles 75 - 25) of ``|flow|`` over each face's
    points; NaN for a face with fewer than ``params.min_face_points`` points of finite flow.
    ``analysis`` must come from :func:`thor.faces.analyze_faces` on ``view``.
    """
    n = analysis.geometry.n_points
    if view.points.shape != (n, 3):
        raise InvalidParameterError(
            f"surface_flows: the view has {view.points.shape[0]} points but the analysis "
            f"{n}; pass the FaceAnalysis of this view"
        )
    curv = _curvature(analysis.geometry)
    grad = curvature_gradients(analysis.geometry, curv, params)
    out = np.full(3, np.nan)
    for a in range(3):
        sel = analysis.faces == analysis.chosen[a]
        flow = np.abs(curvature_flow(grad[sel], analysis.normals[sel], a))
        flow = flow[np.isfinite(flow)]
        if flow.shape[0] >= params.min_face_points:
            q25, q75 = np.percentile(flow, [25.0, 75.0])
            out[a] = float(q75 - q25)
    return out
