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
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thor._extras import requires
from thor._io import StagedOutput, recover_output
from thor._validate import check_int
from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError, SceneError
from thor.synthetic.meshes import load_mesh_set
from thor.synthetic.render import RayGrid, box_roi, cast_depth, quantize_depth
from thor.synthetic.scene_format import InstanceInfo, SceneFrame, occlusion_level, write_frame
from thor.synthetic.scene_layout import (
    LOWER_CAMERA,
    UPPER_CAMERA,
    CameraRig,
    Placement,
    SceneParams,
    arrange_objects,
    hull2d,
    touching_ids,
)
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
        hull2d(Placement(p.class_name, p.mesh.convex_hull, p.object_to_world).world_vertices()[:, :2])
        for p in placements
    ]
    touching = touching_ids(prints, contact_tol_m) if prints else []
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
