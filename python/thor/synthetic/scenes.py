"""Synthetic cluttered scenes with exact ground truth, and their on-disk format.

A *scene* is a set of meshes resting in stable poses (trimesh) on a table top, with
non-intersecting convex footprints, some touching; it is seen by one or more robot-like
cameras (:class:`CameraRig`: height above the table, downward pitch, random yaw), and each
camera gives one *frame*: depth, instance labels, per-instance visible fraction and
occlusion level, intrinsics and pose.

World frame: metres, z up, the table top is the plane z = 0 and the scene is centred near
the origin.  Camera frame: OpenCV (:mod:`thor.camera`).

The frames are written in the ``thor-scene`` format of :mod:`thor.synthetic.scene_format`
(files, fields, visible fraction and occlusion levels are defined there).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._io import StagedOutput, recover_output
from thor._validate import check_int, check_number, check_pair
from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError, SceneError
from thor.synthetic.meshes import load_mesh_set
from thor.synthetic.render import RayGrid, box_roi, cast_depth, quantize_depth
from thor.synthetic.scene_format import InstanceInfo, SceneFrame, occlusion_level, write_frame
from thor.synthetic.sensor import SensorNoise, apply_sensor_noise
from thor.synthetic.views import DEFAULT_INTRINSICS, look_at_pose

with requires("train", "generating scenes (thor.synthetic.scenes)"):
    import open3d as o3d
    import trimesh

__all__ = [
    "CameraRig",
    "LOWER_CAMERA",
    "Placement",
    "SceneParams",
    "UPPER_CAMERA",
    "arrange_objects",
    "generate_scenes",
    "render_frame",
    "rig_pose",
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


# --------------------------------------------------------------------------- placement
def _hull2d(points: NDArray[np.float64]) -> NDArray[np.float64]:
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
            foot = _hull2d(hv[:, :2] - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2])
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


def _touching(prints: list[NDArray[np.float64]], tol: float) -> list[tuple[int, ...]]:
    out: list[list[int]] = [[] for _ in prints]
    for i in range(len(prints)):
        for j in range(i + 1, len(prints)):
            if _separation(prints[i], prints[j]) <= tol:
                out[i].append(j + 1)
                out[j].append(i + 1)
    return [tuple(o) for o in out]


# --------------------------------------------------------------------------- rendering
def rig_pose(rig: CameraRig, target: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    """Camera-to-world pose (4×4) of ``rig`` aimed at ``target`` from a random yaw."""
    jitter = rng.uniform(-rig.target_jitter_m, rig.target_jitter_m, size=2)
    aim = np.array([target[0] + jitter[0], target[1] + jitter[1], 0.0])
    yaw = rng.uniform(0, 2 * np.pi)
    horiz = rig.height_m / math.tan(rig.pitch)
    pos = aim + np.array([horiz * math.cos(yaw), horiz * math.sin(yaw), rig.height_m])
    down = np.array([0.0, 0.0, -1.0])
    if rig.pitch >= math.pi / 2 - 1e-9:
        down = -np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return look_at_pose(pos, aim, down)


def _scene_of(
    vertices_faces: Sequence[tuple[NDArray[np.float64], NDArray[np.int64]]],
) -> tuple[o3d.t.geometry.RaycastingScene, list[int]]:
    scene = o3d.t.geometry.RaycastingScene()
    # open3d's stub makes Tensor's dtype and device required; at run time they default to the
    # array's dtype and CPU:0.
    ids = [
        int(
            scene.add_triangles(
                o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),  # type: ignore[call-overload]
                o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)),  # type: ignore[call-overload]
            )
        )
        for v, f in vertices_faces
    ]
    return scene, ids


def render_frame(
    placements: Sequence[Placement],
    camera_to_world: NDArray[np.float64],
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS,
    *,
    table_m: tuple[float, float] | None = (1.6, 1.2),
    table_thickness_m: float = 0.03,
    depth_unit: float = 0.001,
    noise: SensorNoise | None = None,
    rng: np.random.Generator | None = None,
    none_min_visible: float = 0.95,
    low_min_visible: float = 0.5,
    contact_tol_m: float = 0.002,
    scene_id: str = "frame",
    camera: str = "",
    scene_index: int = 0,
) -> SceneFrame:
    """Render placed objects (instance ids 1…K in order) and the table from one camera.

    ``table_m=None`` renders no table.  Visible fractions are exact pixel counts of the
    noiseless render (see module docstring); ``noise`` (with ``rng``) perturbs the depth only.
    """
    if noise is not None and rng is None:
        raise InvalidParameterError("render_frame: pass rng when noise is given")
    grid = RayGrid(intrinsics)
    geoms: list[tuple[NDArray[np.float64], NDArray[np.int64]]] = [
        (p.world_vertices(), np.asarray(p.mesh.faces)) for p in placements
    ]
    extra = []
    if table_m is not None:
        table = trimesh.creation.box(extents=[table_m[0], table_m[1], table_thickness_m])
        table.apply_translation([0, 0, -table_thickness_m / 2])
        extra.append((np.asarray(table.vertices), np.asarray(table.faces)))
    scene, ids = _scene_of(geoms + extra)
    depth, gid = cast_depth(scene, camera_to_world, grid)
    # geometry id -> instance id (1..K); the table, misses (INVALID_ID) and anything else -> 0
    labels_dtype: type[np.unsignedinteger[Any]] = np.uint8 if len(placements) <= 255 else np.uint16
    lut: NDArray[np.unsignedinteger[Any]] = np.zeros(len(ids) + 1, dtype=labels_dtype)
    for k, g in enumerate(ids[: len(placements)]):
        lut[g] = k + 1
    labels = lut[np.where(gid < len(ids), gid, len(ids))]
    prints = [
        _hull2d(Placement(p.class_name, p.mesh.convex_hull, p.object_to_world).world_vertices()[:, :2])
        for p in placements
    ]
    touching = _touching(prints, contact_tol_m) if prints else []
    instances: dict[int, InstanceInfo] = {}
    counts = np.bincount(labels.reshape(-1).astype(np.int64), minlength=len(placements) + 1)
    for k, p in enumerate(placements):
        v, f = geoms[k]
        alone_scene, _ = _scene_of([(v, f)])
        lo, hi = v.min(0), v.max(0)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        roi = box_roi(corners, camera_to_world, intrinsics)
        if roi is None:
            alone = np.zeros(intrinsics.shape, dtype=np.float32)
        else:
            alone = cast_depth(alone_scene, camera_to_world, grid, roi)[0]
        hit = alone > 0
        n_alone = int(hit.sum())
        n_vis = int(counts[k + 1])
        frac = n_vis / n_alone if n_alone else 0.0
        truncated = bool(hit[0].any() or hit[-1].any() or hit[:, 0].any() or hit[:, -1].any())
        instances[k + 1] = InstanceInfo(
            id=k + 1,
            class_name=p.class_name,
            visible_pixels=n_vis,
            unoccluded_pixels=n_alone,
            visible_fraction=frac,
            occlusion=occlusion_level(frac, none_min_visible, low_min_visible),
            truncated=truncated,
            object_to_world=tuple(tuple(float(x) for x in r) for r in p.object_to_world),
            touching=touching[k],
            source=p.source,
        )
    depth_out: NDArray[np.floating]  # float64 with noise, the float32 render without
    if noise is not None:
        assert rng is not None
        depth_out = apply_sensor_noise(depth, rng, noise)
    else:
        depth_out = depth
    raw = quantize_depth(depth_out, depth_unit)
    meta = {
        "table": None if table_m is None else {"size_m": list(table_m), "thickness_m": table_thickness_m},
        "noise": None if noise is None else noise.to_dict(),
        "occlusion_thresholds": {"none_min_visible": none_min_visible, "low_min_visible": low_min_visible},
        "contact_tol_m": contact_tol_m,
    }
    return SceneFrame(
        scene_id=scene_id,
        depth=raw,
        labels=labels,
        intrinsics=intrinsics,
        camera_to_world=np.asarray(camera_to_world, dtype=np.float64),
        instances=instances,
        depth_unit=depth_unit,
        camera=camera,
        scene_index=scene_index,
        meta=meta,
    )


# --------------------------------------------------------------------------- driver
_FRAME_FILE_RE = re.compile(r"[0-9]{4,}_[A-Za-z0-9_]+(\.json|_depth\.png|_labels\.png)")


def _scene_folder_veto(folder: Path) -> str | None:
    """Why ``folder`` may not be replaced by a scene folder, or None: only a folder holding
    nothing but thor-scene frame files is ever deleted (never, say, a home folder)."""
    if not folder.is_dir() or folder.is_symlink():
        return "is not a folder"
    foreign = sorted(e.name for e in folder.iterdir() if not (e.is_file() and _FRAME_FILE_RE.fullmatch(e.name)))
    if foreign:
        return f"holds {foreign[0]!r}, which is not a thor-scene frame file, so it is not replaced"
    return None


def generate_scenes(
    meshes: Mapping[str, trimesh.Trimesh] | str | Path | Sequence[str | Path] | None,
    out_dir: str | Path,
    n: int,
    seed: int,
    params: SceneParams = SceneParams(),
    *,
    overwrite: bool = False,
) -> list[Path]:
    """Generate ``n`` scenes, each seen by every camera of ``params``, into ``out_dir``.

    ``meshes``: class -> mesh mapping, a mesh folder / file list (:func:`thor.synthetic.meshes.
    load_mesh_set`), or ``None`` for the embedded objects (:mod:`thor.synthetic.procedural`).  Each
    scene draws its classes without replacement (so at most one instance per class), so
    ``params.n_objects`` may not exceed the number of classes.
    Scene ``i`` depends only on ``(seed, i)``.  Returns the JSON paths, scene-major.

    ``out_dir`` must not exist or be empty: a folder of frames is never mixed with another
    run's.  ``overwrite=True`` replaces a folder of thor-scene frames (and nothing else).  The
    frames are written into a staging sibling and the folder appears (or is replaced) at once
    at the end (:class:`thor._io.StagedOutput`), so an interrupted run leaves the old folder
    or nothing, never a part.  Raises :class:`SceneError` if a frame would show no object.
    """
    check_int("generate_scenes", "n", n, lo=0, what="scenes")
    check_int("generate_scenes", "seed", seed, lo=0, what="numpy seeds are non-negative")
    out = Path(out_dir).absolute()
    recover_output(out)
    present = out.exists() or out.is_symlink()
    if present and not out.is_dir():
        raise SceneError(f"scene folder {out_dir}: exists and is not a folder")
    if present and any(out.iterdir()):
        if not overwrite:
            raise SceneError(
                f"scene folder {out_dir}: exists and is not empty; choose another folder, or replace "
                "it with overwrite=True (thor scenes --overwrite)"
            )
        veto = _scene_folder_veto(out)
        if veto:
            raise SceneError(f"scene folder {out_dir}: {veto}")
    if meshes is None:
        from thor.synthetic.procedural import default_objects

        mesh_set = default_objects()
    else:
        mesh_set = load_mesh_set(meshes)
    names = sorted(mesh_set)
    if not names:
        raise SceneError("generate_scenes: the mesh set is empty")
    if params.n_objects[1] > len(names):
        raise SceneError(
            f"SceneParams.n_objects = {tuple(params.n_objects)}: a scene holds at most one instance of "
            f"each class and there are {len(names)} classes ({', '.join(names[:6])}"
            f"{', ...' if len(names) > 6 else ''}); ask for at most {len(names)} objects or add meshes"
        )
    cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    names_out: list[str] = []
    out.parent.mkdir(parents=True, exist_ok=True)  # the staging folder goes beside the target
    with StagedOutput(out) as staged:
        assert staged.path is not None
        for i in range(n):
            rng = np.random.default_rng([seed, i])
            lo, hi = params.n_objects
            k = int(rng.integers(lo, hi + 1))
            chosen = [names[j] for j in rng.choice(len(names), size=k, replace=False)]
            placements = arrange_objects([(c, mesh_set[c]) for c in chosen], rng, params, _pose_cache=cache)
            centre = np.mean([p.object_to_world[:2, 3] for p in placements], axis=0)
            for rig in params.cameras:
                pose = rig_pose(rig, centre, rng)
                frame = render_frame(
                    placements,
                    pose,
                    params.intrinsics,
                    table_m=params.table_m,
                    table_thickness_m=params.table_thickness_m,
                    depth_unit=params.depth_unit_m,
                    noise=params.noise,
                    rng=rng,
                    none_min_visible=params.none_min_visible,
                    low_min_visible=params.low_min_visible,
                    contact_tol_m=params.contact_tol_m,
                    scene_id=f"{i:04d}_{rig.name}",
                    camera=rig.name,
                    scene_index=i,
                )
                if not any(inst.visible_pixels for inst in frame.instances.values()):
                    raise SceneError(
                        f"scene {i} (seed {seed}): the {rig.name} camera sees none of its {len(placements)} "
                        f"objects (region {params.region_m[0]} x {params.region_m[1]} m, camera "
                        f"{rig.height_m} m above the table); use a smaller SceneParams.region_m "
                        "(thor scenes --region) so the objects stay in view"
                    )
                frame.meta["seed"] = seed
                names_out.append(write_frame(frame, staged.path).name)
        try:
            staged.publish(replace=present, replaceable=_scene_folder_veto)
        except FileExistsError as exc:
            raise SceneError(
                f"scene folder {out_dir}: {exc.strerror} (it changed while the scenes were being "
                "written); it was left untouched and nothing was written"
            ) from exc
    return [Path(out_dir) / name for name in names_out]
