"""Ball neighbourhoods, their covariances and closed-form 3x3 eigen-analysis (private).

Shared by :mod:`thor.faces` (normals) and :mod:`thor.curvature` (curvature, its gradient).

- **Neighbourhood** of point i: every point within Euclidean distance ``radius`` (closed
  ball, ``d2 <= radius**2``, the point itself included; paper Sec. IV-D1), summed by the Rust
  grid kernels ``thor._tops.radius_moments`` and ``radius_sums``; no neighbour lists are built.
- **Covariance**: biased (1/count), from the sums of the offsets ``p_j - p_i``.
- **Eigenvalues**: Smith's closed form for symmetric 3x3 matrices, sorted ascending.
- **Normal**: the eigenvector of the smallest eigenvalue, oriented towards the camera.

A point is **valid** if its ball holds at least ``min_neighbours`` points (itself included)
and is not collinear (middle eigenvalue > :data:`COLLINEAR_TOL` x trace); else NaN normals.
Measurements: docs/decisions.md ("Ball neighbourhoods: grid kernels, offsets, closed form").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thor import _tops
from thor._arrays import Float64Array
from thor.errors import DegenerateCloudError

__all__ = [
    "COLLINEAR_TOL",
    "COV_ENTRIES",
    "LocalGeometry",
    "checked_local_geometry",
    "local_geometry",
    "moment_weights",
    "neighbour_sums",
    "second_moments",
    "sym3_eigenvalues",
    "sym3_smallest_eigenvector",
    "tangent_basis",
    "cov6_to_matrix",
]

#: A neighbourhood whose middle eigenvalue is at most this fraction of the trace spans no
#: plane (collinear or coincident points): its normal is undefined.
COLLINEAR_TOL = 1e-9

#: Index pairs (a, b) of the six stored covariance entries xx, xy, xz, yy, yz, zz.
COV_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@dataclass(frozen=True, eq=False)
class LocalGeometry:
    """Ball-neighbourhood statistics of a cloud of n points.

    - ``radius``: the ball radius (cloud units); ``points`` (n, 3): the cloud;
      ``centre`` (3,): its centroid; ``centred`` (n, 3): the points minus ``centre``.
    - ``counts`` (n,) int: points in each ball, the point itself included.
    - ``eigenvalues`` (n, 3): covariance eigenvalues, ascending (cloud units squared).
    - ``normals`` (n, 3): unit normals towards the camera; NaN rows where not ``valid``.
    - ``valid`` (n,) bool: enough neighbours and a non-collinear neighbourhood.
    """

    radius: float
    points: Float64Array
    centre: Float64Array
    centred: Float64Array
    counts: NDArray[np.int64]
    eigenvalues: Float64Array
    normals: Float64Array
    valid: NDArray[np.bool_]

    def __post_init__(self) -> None:
        for name in ("points", "centre", "centred", "counts", "eigenvalues", "normals", "valid"):
            getattr(self, name).setflags(write=False)

    @property
    def n_points(self) -> int:
        """Number of points n."""
        return int(self.counts.shape[0])


def cov6_to_matrix(cov6: Float64Array) -> Float64Array:
    """(n, 6) entries xx, xy, xz, yy, yz, zz -> (n, 3, 3) symmetric matrices."""
    out = np.empty((cov6.shape[0], 3, 3))
    for k, (a, b) in enumerate(COV_ENTRIES):
        out[:, a, b] = cov6[:, k]
        out[:, b, a] = cov6[:, k]
    return out


def sym3_eigenvalues(cov6: Float64Array) -> Float64Array:
    """Eigenvalues (n, 3), ascending, of symmetric 3x3 matrices given as (n, 6) entries.

    Smith's trigonometric closed form; exact ties (e.g. the zero matrix) give equal values.
    """
    # Scale each matrix to a unit largest entry so squares and cubes neither underflow
    # nor overflow; the eigenvalues scale back linearly.
    scale = np.abs(cov6).max(axis=1)
    scale = np.where(scale > 0.0, scale, 1.0)
    a00, a01, a02, a11, a12, a22 = (cov6[:, k] / scale for k in range(6))
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    off = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    safe = np.where(p > 0.0, p, 1.0)
    # det(B) / 2 with B = (A - q I) / p.
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = np.clip(det / (2.0 * safe**3), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    hi = q + 2.0 * p * np.cos(phi)
    lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    mid = 3.0 * q - hi - lo
    out = np.stack([lo, mid, hi], axis=1) * scale[:, None]
    # Rounding can swap nearly equal values; one sort of three columns keeps the contract.
    out.sort(axis=1)
    return out


def sym3_smallest_eigenvector(cov6: Float64Array, lam_min: Float64Array) -> Float64Array:
    """Unit eigenvectors (n, 3) of the smallest eigenvalue ``lam_min`` (n,).

    The largest of the three cross products of the rows of ``A - lam_min I``; a zero row
    triple (an undefined direction) gives a NaN row.
    """
    a00, a01, a02, a11, a12, a22 = (cov6[:, k] for k in range(6))
    r0 = np.stack([a00 - lam_min, a01, a02], axis=1)
    r1 = np.stack([a01, a11 - lam_min, a12], axis=1)
    r2 = np.stack([a02, a12, a22 - lam_min], axis=1)
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], axis=1)
    norms2 = np.einsum("nkc,nkc->nk", cands, cands)
    best = np.argmax(norms2, axis=1)
    rows = np.arange(cov6.shape[0])
    vec: Float64Array = cands[rows, best]
    norm = np.sqrt(norms2[rows, best])
    with np.errstate(invalid="ignore", divide="ignore"):
        vec = vec / norm[:, None]
    vec[~(norm > 0.0)] = np.nan
    return vec


def tangent_basis(normals: Float64Array) -> tuple[Float64Array, Float64Array]:
    """Two unit vectors (n, 3) each, orthonormal to each other and to ``normals`` (n, 3).

    Duff et al. 2017 ("Building an orthonormal basis, revisited"): branch-free, continuous
    except on the sign change of n_z.
    """
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    sign = np.where(nz >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t1 = np.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], axis=1)
    t2 = np.stack([b, sign + ny * ny * a, -ny], axis=1)
    return t1, t2


def neighbour_sums(geo: LocalGeometry, weights: Float64Array) -> Float64Array:
    """Sums (n, k) over each point's neighbours (itself excluded) of per-point ``weights`` (n, k)."""
    return _tops.radius_sums(geo.points, geo.radius, weights)


def second_moments(
    centred: Float64Array, sums: Float64Array, degree: Float64Array
) -> tuple[Float64Array, Float64Array]:
    """First (n, 3) and second (n, 6) moments of the offsets ``p_j - p_i`` over neighbours.

    ``centred`` (n, 3): the points minus a common centre; ``sums`` (n, 9): neighbour sums of
    ``[p, p_a p_b for COV_ENTRIES]``; ``degree`` (n,): neighbour counts (itself excluded).
    """
    s1 = sums[:, :3]
    first = s1 - degree[:, None] * centred
    m2 = np.empty((centred.shape[0], 6))
    for k, (a, b) in enumerate(COV_ENTRIES):
        pa, pb = centred[:, a], centred[:, b]
        m2[:, k] = sums[:, 3 + k] - pa * s1[:, b] - pb * s1[:, a] + degree * pa * pb
    return first, m2


def moment_weights(centred: Float64Array) -> Float64Array:
    """Per-point ``[p, p_a p_b for COV_ENTRIES]`` (n, 9) for :func:`second_moments`."""
    w = np.empty((centred.shape[0], 9))
    w[:, :3] = centred
    for k, (a, b) in enumerate(COV_ENTRIES):
        np.multiply(centred[:, a], centred[:, b], out=w[:, 3 + k])
    return w


def local_geometry(
    points: Float64Array,
    camera_position: Float64Array,
    radius: float,
    min_neighbours: int,
) -> LocalGeometry:
    """Ball neighbourhoods of ``points`` (n, 3), finite float64, already validated.

    ``radius`` in the points' unit; ``camera_position`` (3,) orients the normals:
    ``normal . (camera - p) >= 0``.  Moments are sums of neighbour offsets ``p_j - p_i``
    (``thor._tops.radius_moments``), so their precision does not depend on the cloud's size.
    """
    degree, first, m2 = _tops.radius_moments(points, radius)
    centre = points.mean(axis=0)
    centred = points - centre
    counts = degree + 1
    mean = first / counts[:, None]
    cov6 = m2 / counts[:, None]
    for k, (a, b) in enumerate(COV_ENTRIES):
        cov6[:, k] -= mean[:, a] * mean[:, b]
    lam, normals = _tops.sym3_eigen(cov6)
    trace = lam.sum(axis=1)
    valid = (counts >= min_neighbours) & (lam[:, 1] > COLLINEAR_TOL * trace)
    valid &= np.isfinite(normals[:, 0])
    normals[~valid] = np.nan
    towards = np.einsum("ij,ij->i", normals, camera_position[None, :] - points)
    normals[towards < 0.0] *= -1.0
    return LocalGeometry(
        radius=float(radius),
        points=points,
        centre=centre,
        centred=centred,
        counts=counts,
        eigenvalues=lam,
        normals=normals,
        valid=valid,
    )


def checked_local_geometry(
    points: Float64Array, camera_position: Float64Array, radius: float, min_neighbours: int, name: str
) -> LocalGeometry:
    """:func:`local_geometry` of a cloud that must give normals: the same result, or a
    :class:`~thor.errors.DegenerateCloudError` (naming the cloud ``name``) if it has fewer
    than ``min_neighbours`` points or no point with a valid neighbourhood."""
    n = points.shape[0]
    if n < min_neighbours:
        raise DegenerateCloudError(
            f"{name}: {n} points, but a normal needs a neighbourhood of at least "
            f"min_neighbours={min_neighbours} points; the object is too small or too occluded"
        )
    geo = local_geometry(points, camera_position, radius, min_neighbours)
    if not geo.valid.any():
        raise DegenerateCloudError(
            f"{name}: no point has {min_neighbours} points (itself included) within "
            f"radius={radius!r} on a non-collinear neighbourhood; the cloud is too sparse for "
            "this radius -- raise the radius to a few point spacings"
        )
    return geo
