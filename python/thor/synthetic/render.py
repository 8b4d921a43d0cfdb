"""Synthetic training views of one mesh: camera on a sphere (paper Sec. VI-A1), CPU ray-cast depth.

- **Object frame**: the mesh's own coordinates (metres); the view sphere is centred on the
  centre of the mesh's axis-aligned bounding box.  Sphere angles, camera poses and the
  front/side/top groups are in :mod:`thor.synthetic.views`.
- **Camera frame**: OpenCV (x right, y down, z forward), as in :mod:`thor.camera`.  Every
  :class:`RenderedView` holds its cloud **in the camera frame**, so the camera is at the
  origin looking along +z (:data:`thor.camera.CAMERA_POSITION`/``CAMERA_DIRECTION``);
  ``camera_to_object`` (4×4) maps it to the object frame.
- **Depth**: z-depth in metres (not ray length), quantized to ``depth_unit`` (1 mm) before
  back-projection, like a sensor PNG (:func:`render_view`).

One :class:`MeshRaycaster` (an Open3D ``RaycastingScene``) per mesh serves all views; only the
pixels inside the projection of the mesh's bounding box are cast (exact: no other ray hits it).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._validate import check_number
from thor.camera import CameraIntrinsics, pixels_to_points
from thor.errors import InvalidParameterError, MeshError
from thor.groups import main_view_axes, view_groups
from thor.synthetic.sensor import SensorNoise, apply_sensor_noise
from thor.synthetic.views import (
    DEFAULT_INTRINSICS,
    ViewSphere,
    camera_pose_on_sphere,
    sphere_angles,
)

with requires("train", "rendering views (thor.synthetic.render)"):
    import open3d as o3d
    import trimesh

__all__ = [
    "MeshRaycaster",
    "RayGrid",
    "RenderedView",
    "box_roi",
    "cast_depth",
    "iter_views",
    "quantize_depth",
    "render_view",
    "render_views",
]


def quantize_depth(depth_m: NDArray[np.floating], depth_unit: float = 0.001) -> NDArray[np.uint16]:
    """Depth in metres (0 or non-finite = none) -> uint16 counts of ``depth_unit``.

    Depths that do not fit in uint16 become 0 (invalid), never a clipped wrong value.
    """
    if not (math.isfinite(depth_unit) and depth_unit > 0):
        raise InvalidParameterError(f"depth_unit={depth_unit!r} must be > 0 metres")
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        q = np.rint(np.where(np.isfinite(d) & (d > 0), d, 0.0) / depth_unit)
    q[(q > 65535) | (q < 0)] = 0
    return q.astype(np.uint16)


class RayGrid:
    """Per-pixel camera-frame ray directions (H, W, 3) float32 with z = 1, for one camera."""

    def __init__(self, intrinsics: CameraIntrinsics) -> None:
        k = intrinsics
        u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
        v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
        grid = np.empty((k.height, k.width, 3), dtype=np.float32)
        grid[:, :, 0] = u[None, :]
        grid[:, :, 1] = v[:, None]
        grid[:, :, 2] = 1.0
        self.intrinsics = k
        self.dirs = grid


def box_roi(
    corners_world: NDArray[np.float64], pose: NDArray[np.float64], k: CameraIntrinsics
) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (r0, r1, c0, c1) holding the projection of the box corners (8, 3).

    ``None`` if the box is entirely behind the camera; the full image if it straddles the
    camera plane.
    """
    pc = (corners_world - pose[:3, 3]) @ pose[:3, :3]
    z = pc[:, 2]
    if np.all(z <= 0):
        return None
    if np.any(z <= 1e-6):
        return 0, k.height, 0, k.width
    u = k.fx * pc[:, 0] / z + k.cx
    v = k.fy * pc[:, 1] / z + k.cy
    c0 = max(0, int(math.floor(u.min())) - 1)
    c1 = min(k.width, int(math.ceil(u.max())) + 2)
    r0 = max(0, int(math.floor(v.min())) - 1)
    r1 = min(k.height, int(math.ceil(v.max())) + 2)
    if c0 >= c1 or r0 >= r1:
        return None
    return r0, r1, c0, c1


def cast_depth(
    scene: o3d.t.geometry.RaycastingScene,
    pose: NDArray[np.float64],
    grid: RayGrid,
    roi: tuple[int, int, int, int] | None = None,
    *,
    nthreads: int = 0,
) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """Cast the camera's rays (inside ``roi``) into ``scene``.

    Returns z-depth (H, W) float32 metres (0 where nothing is hit) and geometry ids (H, W)
    uint32 (``RaycastingScene.INVALID_ID`` where nothing is hit).
    """
    k = grid.intrinsics
    depth = np.zeros((k.height, k.width), dtype=np.float32)
    ids = np.full((k.height, k.width), o3d.t.geometry.RaycastingScene.INVALID_ID, dtype=np.uint32)
    r0, r1, c0, c1 = roi if roi is not None else (0, k.height, 0, k.width)
    if r0 >= r1 or c0 >= c1:
        return depth, ids
    sub = grid.dirs[r0:r1, c0:c1].reshape(-1, 3)
    rays = np.empty((sub.shape[0], 6), dtype=np.float32)
    rays[:, :3] = pose[:3, 3]
    np.matmul(sub, pose[:3, :3].T.astype(np.float32), out=rays[:, 3:])
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)
    t = ans["t_hit"].numpy().reshape(r1 - r0, c1 - c0)
    g = ans["geometry_ids"].numpy().reshape(r1 - r0, c1 - c0)
    hit = np.isfinite(t)
    depth[r0:r1, c0:c1] = np.where(hit, t, 0.0)
    ids[r0:r1, c0:c1] = g
    return depth, ids


class MeshRaycaster:
    """An Open3D ``RaycastingScene`` of one mesh, reused across views.  Not picklable:
    build one per process (a worker builds its own from the pickled trimesh)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        if len(mesh.faces) == 0:
            raise MeshError(f"mesh {mesh.metadata.get('thor_source', '<mesh>')} has no triangles")
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        # open3d's stub makes Tensor's dtype and device required; at run time they default to the
        # array's dtype and CPU:0.
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),  # type: ignore[call-overload]
            o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.uint32)),  # type: ignore[call-overload]
        )
        lo, hi = mesh.bounds
        self.centre: NDArray[np.float64] = (lo + hi) / 2
        self.corners: NDArray[np.float64] = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        self._grids: dict[CameraIntrinsics, RayGrid] = {}

    def grid(self, intrinsics: CameraIntrinsics) -> RayGrid:
        g = self._grids.get(intrinsics)
        if g is None:
            g = self._grids[intrinsics] = RayGrid(intrinsics)
        return g

    def depth(
        self, camera_to_object: NDArray[np.float64], intrinsics: CameraIntrinsics, *, nthreads: int = 0
    ) -> NDArray[np.float32]:
        """Z-depth image (H, W) float32 metres, 0 where the mesh is not hit."""
        roi = box_roi(self.corners, camera_to_object, intrinsics)
        if roi is None:
            return np.zeros(intrinsics.shape, dtype=np.float32)
        return cast_depth(self.scene, camera_to_object, self.grid(intrinsics), roi, nthreads=nthreads)[0]


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One training view.

    ``points`` (n, 3) float64 metres are **in the camera frame** (OpenCV; camera at the
    origin looking along +z), back-projected from the quantized depth of the hit pixels
    (``pixels``: flat row-major indices, increasing).  ``camera_to_object`` (4×4) maps camera
    coordinates to the object (mesh) frame.  Angles in radians.
    """

    index: int
    polar: float
    azimuth: float
    groups: frozenset[str]
    points: NDArray[np.float64] = field(repr=False)
    pixels: NDArray[np.intp] = field(repr=False)
    camera_to_object: NDArray[np.float64] = field(repr=False)

    @property
    def points_object(self) -> NDArray[np.float64]:
        """The cloud (n, 3) in the object frame, metres."""
        points: NDArray[np.float64] = self.points @ self.camera_to_object[:3, :3].T + self.camera_to_object[:3, 3]
        return points

    @property
    def camera_position_object(self) -> NDArray[np.float64]:
        """Camera centre (3,) in the object frame, metres."""
        position: NDArray[np.float64] = self.camera_to_object[:3, 3].copy()
        return position

    @property
    def camera_direction_object(self) -> NDArray[np.float64]:
        """Unit viewing direction (3,) in the object frame."""
        direction: NDArray[np.float64] = self.camera_to_object[:3, 2].copy()
        return direction


def render_view(
    raycaster: MeshRaycaster,
    index: int,
    sphere: ViewSphere = ViewSphere(),
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS,
    *,
    depth_unit: float | None = 0.001,
    nthreads: int = 0,
    distance_m: float | None = None,
    noise: SensorNoise | None = None,
    rng: np.random.Generator | None = None,
    _angles: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    _axes: dict[str, int] | None = None,
) -> RenderedView:
    """Render view ``index`` (see :func:`sphere_angles`) of the raycaster's mesh.

    A camera at polar angle θ (from the object's +z axis) and azimuth φ (from +x towards +y)
    sits at ``centre + d (sinθ cosφ, sinθ sinφ, cosθ)`` and looks at the centre; its image
    "down" (camera +y) is the sphere's e_θ (towards increasing θ, i.e. the object's −z side for
    θ away from the poles), its image "right" (camera +x) is e_φ.  Rays have direction
    ``((u−cx)/fx, (v−cy)/fy, 1)`` in the camera frame, so Open3D's hit distance is the z-depth.

    ``depth_unit=None`` keeps the float32 depth instead of quantizing it.  ``distance_m``
    (metres from the mesh's centre) replaces the sphere's distance for this view;
    ``noise`` (with ``rng``) passes the ideal depth through the sensor model
    (:func:`thor.synthetic.sensor.apply_sensor_noise`) before quantization, as a frame
    of :mod:`thor.synthetic.scenes` is.
    """
    if noise is not None and rng is None:
        raise InvalidParameterError("render_view: pass rng when noise is given")
    if distance_m is not None:
        check_number("render_view", "distance_m", distance_m, lo=0, lo_open=True, unit="metres")
    polar_all, az_all = _angles if _angles is not None else sphere_angles(sphere)
    if not 0 <= index < polar_all.shape[0]:
        raise InvalidParameterError(f"view index {index} is outside the sphere's {polar_all.shape[0]} views")
    polar, az = float(polar_all[index]), float(az_all[index])
    axes = _axes if _axes is not None else main_view_axes(raycaster.mesh)
    dist = sphere.distance_for(raycaster.mesh, intrinsics) if distance_m is None else distance_m
    pose = camera_pose_on_sphere(polar, az, dist, raycaster.centre)
    depth = raycaster.depth(pose, intrinsics, nthreads=nthreads)
    if noise is not None:
        assert rng is not None
        depth = apply_sensor_noise(depth, rng, noise).astype(np.float32)
    flat = depth.reshape(-1)
    if depth_unit is not None:
        q = quantize_depth(depth, depth_unit).reshape(-1)
        pixels = np.flatnonzero(q)
        z = q[pixels].astype(np.float64) * depth_unit
    else:
        pixels = np.flatnonzero(flat > 0)
        z = flat[pixels].astype(np.float64)
    points = pixels_to_points(pixels, z, intrinsics)
    groups = view_groups(pose[None, :3, 2], axes, sphere.overlap)[0]
    return RenderedView(index, polar, az, groups, points, pixels, pose)


def iter_views(
    mesh: trimesh.Trimesh,
    sphere: ViewSphere = ViewSphere(),
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS,
    indices: Sequence[int] | None = None,
    *,
    depth_unit: float | None = 0.001,
    nthreads: int = 0,
) -> Iterator[RenderedView]:
    """Lazily render the views ``indices`` (default: all) of ``mesh``, in that order.

    Deterministic: a view depends only on (mesh, sphere, intrinsics, index), so any split
    of the indices over workers gives identical views.
    """
    rc = MeshRaycaster(mesh)
    angles = sphere_angles(sphere)
    axes = main_view_axes(mesh)
    idx = range(angles[0].shape[0]) if indices is None else indices
    for i in idx:
        yield render_view(
            rc,
            int(i),
            sphere,
            intrinsics,
            depth_unit=depth_unit,
            nthreads=nthreads,
            _angles=angles,
            _axes=axes,
        )


def _render_chunk(
    mesh: trimesh.Trimesh,
    sphere: ViewSphere,
    intrinsics: CameraIntrinsics,
    indices: list[int],
    depth_unit: float | None,
    nthreads: int,
) -> list[RenderedView]:
    return list(iter_views(mesh, sphere, intrinsics, indices, depth_unit=depth_unit, nthreads=nthreads))


def render_views(
    mesh: trimesh.Trimesh,
    sphere: ViewSphere = ViewSphere(),
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS,
    indices: Sequence[int] | None = None,
    *,
    depth_unit: float | None = 0.001,
    n_jobs: int = 1,
    backend: Literal["threads", "processes"] = "threads",
) -> list[RenderedView]:
    """Render views of ``mesh`` (default: all of the sphere), ordered as ``indices``.

    ``n_jobs > 1`` splits the views into contiguous chunks: ``"threads"`` share one
    raycaster (Open3D releases the GIL in ``cast_rays``; each call then uses one thread);
    ``"processes"`` (joblib/loky) build one raycaster per chunk.  Output is identical for
    every ``n_jobs`` and backend.  ``n_jobs=1`` is the fastest or close to it; to render a
    library, parallelize over meshes (processes, ``nthreads=1`` in :func:`iter_views`).
    Measurements: docs/decisions.md ("Rendering views: one job per mesh").
    """
    n_views = sphere_angles(sphere)[0].shape[0]
    idx = list(range(n_views)) if indices is None else [int(i) for i in indices]
    if n_jobs < 1:
        raise InvalidParameterError(f"n_jobs={n_jobs} must be >= 1")
    if n_jobs == 1 or len(idx) <= 1:
        return list(iter_views(mesh, sphere, intrinsics, idx, depth_unit=depth_unit))
    n_chunks = min(len(idx), n_jobs * 4)
    chunks = [list(c) for c in np.array_split(np.asarray(idx), n_chunks) if len(c)]
    if backend == "threads":
        from concurrent.futures import ThreadPoolExecutor

        rc = MeshRaycaster(mesh)
        angles = sphere_angles(sphere)
        axes = main_view_axes(mesh)

        def work(chunk: list[int]) -> list[RenderedView]:
            return [
                render_view(
                    rc,
                    i,
                    sphere,
                    intrinsics,
                    depth_unit=depth_unit,
                    nthreads=1,
                    _angles=angles,
                    _axes=axes,
                )
                for i in chunk
            ]

        with ThreadPoolExecutor(max_workers=n_jobs) as ex:
            parts = list(ex.map(work, chunks))
    elif backend == "processes":
        with requires("train", "rendering views in processes (thor.synthetic.render)"):
            from joblib import Parallel, delayed

        parts = Parallel(n_jobs=n_jobs, backend="loky")(
            delayed(_render_chunk)(mesh, sphere, intrinsics, c, depth_unit, 1) for c in chunks
        )
    else:
        raise InvalidParameterError(f"backend={backend!r} must be 'threads' or 'processes'")
    return [v for part in parts for v in part]
