"""Where a synthetic scene's objects are and what sees them: :class:`CameraRig`,
:class:`SceneParams`, and :func:`arrange_objects`, which rests meshes in random stable poses
(trimesh) on the table top with disjoint convex footprints, some touching.

World frame: metres, z up, the table top is the plane z = 0 and the scene is centred near
the origin.  Rendering and writing the frames is :mod:`thor.synthetic.scenes`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._validate import check_int, check_number, check_pair
from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError, SceneError
from thor.synthetic.sensor import SensorNoise
from thor.synthetic.views import DEFAULT_INTRINSICS

with requires("train", "generating scenes (thor.synthetic.scene_layout)"):
    import open3d as o3d
    import trimesh

__all__ = [
    "CameraRig",
    "LOWER_CAMERA",
    "Placement",
    "SceneParams",
    "UPPER_CAMERA",
    "arrange_objects",
    "hull2d",
    "touching_ids",
]


@dataclass(frozen=True)
class CameraRig:
    """A robot-mounted camera: ``height_m`` above the table, optical axis pitched down by
    ``pitch`` radians from horizontal, aimed at the scene centre from a random yaw."""

    name: str
    height_m: float
    pitch: float
    target_jitter_m: float = 0.02

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise InvalidParameterError(
                f"CameraRig.name={self.name!r} must be a non-empty alphanumeric name (file names)"
            )
        check_number("CameraRig", "height_m", self.height_m, lo=0, lo_open=True, unit="metres")
        check_number("CameraRig", "pitch", self.pitch, lo=0, hi=math.pi / 2, lo_open=True, unit="radians")
        check_number("CameraRig", "target_jitter_m", self.target_jitter_m, lo=0, unit="metres")


#: Like OCID's lower and upper cameras: about 0.9 m and 1.1 m from the table centre.
LOWER_CAMERA = CameraRig("lower", height_m=0.45, pitch=math.radians(30.0))
UPPER_CAMERA = CameraRig("upper", height_m=0.80, pitch=math.radians(48.0))


@dataclass(frozen=True)
class SceneParams:
    """How scenes are generated (metres, radians, pixels)."""

    n_objects: tuple[int, int] = (3, 6)
    region_m: tuple[float, float] = (0.60, 0.45)
    table_m: tuple[float, float] = (1.6, 1.2)
    table_thickness_m: float = 0.03
    touch_probability: float = 0.6
    gap_m: float = 0.0005
    contact_tol_m: float = 0.002
    max_tries: int = 200
    cameras: tuple[CameraRig, ...] = (LOWER_CAMERA, UPPER_CAMERA)
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS
    depth_unit_m: float = 0.001
    noise: SensorNoise | None = field(default_factory=SensorNoise)
    none_min_visible: float = 0.95
    low_min_visible: float = 0.5

    def __post_init__(self) -> None:
        owner = "SceneParams"
        lo, hi = check_pair(owner, "n_objects", self.n_objects, lo=1, strict=False)
        if lo != int(lo) or hi != int(hi):
            raise InvalidParameterError(f"{owner}.n_objects = {self.n_objects!r}: must be whole numbers (min, max)")
        for name in ("region_m", "table_m"):
            size = getattr(self, name)
            if not (isinstance(size, tuple) and len(size) == 2):
                raise InvalidParameterError(f"{owner}.{name} = {size!r}: must be (x, y) sizes in metres")
            for v in size:
                check_number(owner, name, v, lo=0, lo_open=True, unit="metres, each size")
        if self.region_m[0] > self.table_m[0] or self.region_m[1] > self.table_m[1]:
            raise InvalidParameterError(
                f"{owner}.region_m = {tuple(self.region_m)!r}: the placement region must fit on the table "
                f"(table_m = {tuple(self.table_m)!r} m): objects rest on the table top"
            )
        check_number(owner, "table_thickness_m", self.table_thickness_m, lo=0, lo_open=True, unit="metres")
        check_number(owner, "touch_probability", self.touch_probability, lo=0, hi=1)
        check_number(owner, "gap_m", self.gap_m, lo=0, unit="metres")
        check_number(owner, "contact_tol_m", self.contact_tol_m, lo=0, unit="metres")
        check_int(owner, "max_tries", self.max_tries, lo=1)
        check_number(owner, "none_min_visible", self.none_min_visible, lo=0, hi=1)
        check_number(owner, "low_min_visible", self.low_min_visible, lo=0, hi=1)
        if not (0 <= self.low_min_visible <= self.none_min_visible <= 1):
            raise InvalidParameterError(
                f"occlusion thresholds low_min_visible={self.low_min_visible} and "
                f"none_min_visible={self.none_min_visible} must satisfy 0 <= low <= none <= 1"
            )
        if not self.cameras:
            raise InvalidParameterError("SceneParams.cameras must hold at least one CameraRig")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise InvalidParameterError(f"SceneParams.cameras have repeated names {names}")
        check_number(owner, "depth_unit_m", self.depth_unit_m, lo=0, lo_open=True, unit="metres per unit")


@dataclass(frozen=True, eq=False)
class Placement:
    """A mesh placed in the world: ``object_to_world`` (4×4) applied to ``mesh``."""

    class_name: str
    mesh: trimesh.Trimesh = field(repr=False)
    object_to_world: NDArray[np.float64] = field(repr=False)
    source: str = ""

    def world_vertices(self) -> NDArray[np.float64]:
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        world: NDArray[np.float64] = v @ self.object_to_world[:3, :3].T + self.object_to_world[:3, 3]
        return world


def hull2d(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Convex hull (m, 2) of 2-D points (n, 2), counter-clockwise."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    return np.asarray(points[hull.vertices], dtype=np.float64)


def _axes(poly: NDArray[np.float64]) -> NDArray[np.float64]:
    e = np.roll(poly, -1, axis=0) - poly
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    axes: NDArray[np.float64] = n[norm[:, 0] > 0] / norm[norm[:, 0] > 0]
    return axes


def _separation(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Largest separating gap (m) between convex polygons over their edge normals; < 0
    means they overlap (by at least that much along every axis)."""
    ax = np.vstack([_axes(a), _axes(b)])
    pa = a @ ax.T
    pb = b @ ax.T
    gap = np.maximum(pb.min(0) - pa.max(0), pa.min(0) - pb.max(0))
    return float(gap.max())


_MAX_HULL_FACES = 300  # stable poses are computed on a hull decimated to about this size


def _stable_poses(
    mesh: trimesh.Trimesh, cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Stable resting poses (k, 4, 4) and their probabilities (k,) of ``mesh`` (trimesh).

    Computed on the convex hull (all that matters for resting on a plane) with the mesh's
    centre of mass; a hull of more than ``_MAX_HULL_FACES`` faces is first decimated, since
    trimesh's cost grows with the number of hull faces.
    """
    key = id(mesh)
    if key not in cache:
        hull = mesh.convex_hull
        if len(hull.faces) > _MAX_HULL_FACES:
            o3 = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(np.asarray(hull.vertices, dtype=np.float64)),
                o3d.utility.Vector3iVector(np.asarray(hull.faces, dtype=np.int32)),
            ).simplify_quadric_decimation(_MAX_HULL_FACES)
            hull = trimesh.Trimesh(np.asarray(o3.vertices), np.asarray(o3.triangles)).convex_hull
        com = mesh.center_mass if mesh.is_volume else mesh.centroid
        transforms, probs = hull.compute_stable_poses(center_mass=com)
        if len(transforms) == 0:
            transforms, probs = np.eye(4)[None], np.ones(1)
        probs = np.asarray(probs, dtype=np.float64)
        cache[key] = (np.asarray(transforms), probs / probs.sum())
    return cache[key]


def arrange_objects(
    meshes: Sequence[tuple[str, trimesh.Trimesh]],
    rng: np.random.Generator,
    params: SceneParams = SceneParams(),
    *,
    _pose_cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] | None = None,
) -> list[Placement]:
    """Place the meshes on the table in random stable poses, footprints disjoint.

    The first mesh goes at a random point of the placement region; each next one, with
    probability ``touch_probability``, is pushed against a random placed object (its
    convex footprint ends ``gap_m`` from the nearest one), otherwise dropped at random.
    Raises :class:`SceneError` if a mesh cannot fit after ``max_tries`` attempts.
    """
    cache = {} if _pose_cache is None else _pose_cache
    rx, ry = params.region_m[0] / 2, params.region_m[1] / 2
    placed: list[Placement] = []
    prints: list[NDArray[np.float64]] = []
    centres: list[NDArray[np.float64]] = []
    for name, mesh in meshes:
        transforms, probs = _stable_poses(mesh, cache)
        hull_v = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
        ok = False
        for _ in range(params.max_tries):
            t = transforms[rng.choice(len(transforms), p=probs)]
            yaw = rng.uniform(0, 2 * np.pi)
            rz = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
            pose = rz @ t
            hv = hull_v @ pose[:3, :3].T + pose[:3, 3]
            lo, hi = hv.min(0), hv.max(0)
            pose[:3, 3] -= [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]
            foot = hull2d(hv[:, :2] - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2])
            half = (hi[:2] - lo[:2]) / 2
            if half[0] > rx or half[1] > ry:
                continue
            if placed and rng.random() < params.touch_probability:
                anchor = centres[int(rng.integers(len(centres)))]
                ang = rng.uniform(0, 2 * np.pi)
                u = np.array([math.cos(ang), math.sin(ang)])

                def gap(
                    s: float,
                    anchor: NDArray[np.float64] = anchor,
                    u: NDArray[np.float64] = u,
                    foot: NDArray[np.float64] = foot,
                ) -> float:
                    c = anchor + s * u
                    return min(_separation(foot + c, p) for p in prints)

                s_hi = 0.01
                while gap(s_hi) < params.gap_m and s_hi < 2.0:
                    s_hi *= 1.5
                s_lo = 0.0
                for _ in range(30):
                    mid = (s_lo + s_hi) / 2
                    if gap(mid) < params.gap_m:
                        s_lo = mid
                    else:
                        s_hi = mid
                centre = anchor + s_hi * u
            else:
                centre = rng.uniform([-rx + half[0], -ry + half[1]], [rx - half[0], ry - half[1]])
            if np.any(np.abs(centre) + half > np.array([rx, ry]) + 1e-9):
                continue
            fp = foot + centre
            if prints and min(_separation(fp, p) for p in prints) < params.gap_m * 0.5:
                continue
            pose[:2, 3] += centre
            placed.append(Placement(name, mesh, pose, str(mesh.metadata.get("thor_source", ""))))
            prints.append(fp)
            centres.append(centre)
            ok = True
            break
        if not ok:
            raise SceneError(
                f"mesh {name!r} ({mesh.metadata.get('thor_source', 'in memory')}, extents "
                f"{np.round(mesh.extents, 3).tolist()} m) could not be placed without overlap in "
                f"the {params.region_m[0]} x {params.region_m[1]} m region after "
                f"{params.max_tries} tries with {len(placed)} objects already placed; enlarge "
                "SceneParams.region_m or use fewer / smaller objects"
            )
    return placed


def touching_ids(prints: list[NDArray[np.float64]], tol: float) -> list[tuple[int, ...]]:
    """For each convex footprint (m, 2) of ``prints``, the 1-based indices of the others
    within ``tol`` metres of it (the objects it touches)."""
    out: list[list[int]] = [[] for _ in prints]
    for i in range(len(prints)):
        for j in range(i + 1, len(prints)):
            if _separation(prints[i], prints[j]) <= tol:
                out[i].append(j + 1)
                out[j].append(i + 1)
    return [tuple(o) for o in out]
