"""Cluttered scenes: exact labels/visible fractions on constructed cases, placement,
sensor noise, on-disk round trip, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from thor.errors import InvalidParameterError, SceneError
from thor.synthetic.procedural import default_objects, make_object
from thor.synthetic.scene_format import list_frames, occlusion_level, read_frame, write_frame
from thor.synthetic.scene_layout import _separation
from thor.synthetic.scenes import (
    LOWER_CAMERA,
    UPPER_CAMERA,
    CameraRig,
    Placement,
    SceneParams,
    arrange_objects,
    generate_scenes,
    render_frame,
    rig_pose,
)
from thor.synthetic.sensor import SensorNoise, apply_sensor_noise, depth_sigma
from thor.synthetic.views import DEFAULT_INTRINSICS, look_at_pose


def _at(mesh: trimesh.Trimesh, xyz: tuple[float, float, float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = xyz
    return t


# camera on +x at 1 m, 3 cm above the table, looking at -x (world +y is image right)
POSE = look_at_pose(np.array([1.0, 0.0, 0.03]), np.array([0.0, 0.0, 0.03]), np.array([0, 0, -1.0]))


def test_object_fully_hidden_behind_a_box_has_visible_fraction_zero() -> None:
    ball = make_object("tennis_ball")
    wall = trimesh.creation.box(extents=[0.02, 0.3, 0.3])
    placements = [
        Placement("tennis_ball", ball, _at(ball, (0, 0, 0))),
        Placement("wall", wall, _at(wall, (0.4, 0, 0.03))),
    ]
    f = render_frame(placements, POSE, table_m=None)
    hidden, box = f.instances[1], f.instances[2]
    assert hidden.unoccluded_pixels > 500
    assert hidden.visible_pixels == 0 and hidden.visible_fraction == 0.0
    assert hidden.occlusion == "high"
    assert box.visible_fraction == 1.0 and box.occlusion == "none"
    assert not (f.labels == 1).any()
    assert (f.labels == 2).sum() == box.visible_pixels


def test_half_occluded_target_is_exactly_half_visible() -> None:
    # a square facing the camera, symmetric about the optical axis (cx = 319.5), and an
    # occluder covering world y >= 0 (the image's right half, columns >= 320)
    target = trimesh.creation.box(extents=[0.01, 0.2, 0.2])
    occluder = trimesh.creation.box(extents=[0.01, 0.5, 0.6])
    placements = [
        Placement("target", target, _at(target, (0.0, 0.0, 0.03))),
        Placement("occluder", occluder, _at(occluder, (0.3, 0.25, 0.03))),
    ]
    f = render_frame(placements, POSE, table_m=None)
    t = f.instances[1]
    assert t.unoccluded_pixels % 2 == 0
    assert t.visible_pixels * 2 == t.unoccluded_pixels
    assert t.visible_fraction == 0.5 and t.occlusion == "low"
    cols = np.nonzero(f.labels == 1)[1]
    assert cols.max() == 319
    # depth of the target face: camera at x = 1, face at x = 0.005
    d = f.depth_m
    np.testing.assert_allclose(d[f.labels == 1], 0.995, atol=0.0005 + 1e-9)


def test_occlusion_levels() -> None:
    assert occlusion_level(1.0) == "none"
    assert occlusion_level(0.95) == "none"
    assert occlusion_level(0.9) == "low"
    assert occlusion_level(0.5) == "low"
    assert occlusion_level(0.49) == "high"
    assert occlusion_level(0.8, none_min=0.8, low_min=0.2) == "none"


def test_arrangement_is_non_intersecting_and_resting() -> None:
    objs = default_objects()
    names = ["mug", "soup_can", "foam_brick", "bottle", "bowl", "hammer"]
    rng = np.random.default_rng(3)
    params = SceneParams(touch_probability=1.0)
    placements = arrange_objects([(n, objs[n]) for n in names], rng, params)
    assert [p.class_name for p in placements] == names
    verts = [p.world_vertices() for p in placements]
    for v in verts:
        assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        assert np.all(np.abs(v[:, :2]).max(0) <= np.array(params.region_m) / 2 + 1e-9)
    from scipy.spatial import ConvexHull

    prints = [v[ConvexHull(v[:, :2]).vertices, :2] for v in verts]
    gaps = [_separation(prints[i], prints[j]) for i in range(len(prints)) for j in range(i + 1, len(prints))]
    assert min(gaps) >= params.gap_m * 0.5
    # with touch_probability 1 every object after the first rests against another
    near = [min(_separation(prints[i], prints[j]) for j in range(len(prints)) if j != i) for i in range(len(prints))]
    assert max(near) < params.gap_m + 1e-4
    # no surface point of one object lies inside another (Open3D occupancy)
    for i, pi in enumerate(placements):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(verts[i].astype(np.float32)),
            o3d.core.Tensor(np.asarray(pi.mesh.faces, dtype=np.uint32)),
        )
        for j in range(len(placements)):
            if i != j:
                pts = verts[j].astype(np.float32)
                assert scene.compute_occupancy(o3d.core.Tensor(pts)).numpy().sum() == 0


def test_objects_that_cannot_fit_raise_scene_error_naming_the_mesh() -> None:
    plate = make_object("plate")
    with pytest.raises(SceneError, match=r"'plate'.*region"):
        arrange_objects([("plate", plate)], np.random.default_rng(0), SceneParams(region_m=(0.2, 0.2), max_tries=20))
    boxes = [(f"box{i}", make_object("cracker_box")) for i in range(12)]
    with pytest.raises(SceneError, match="could not be placed"):
        arrange_objects(boxes, np.random.default_rng(0), SceneParams(region_m=(0.45, 0.45), max_tries=30))


def test_rig_pose_height_and_pitch() -> None:
    rng = np.random.default_rng(0)
    for rig in (LOWER_CAMERA, UPPER_CAMERA):
        pose = rig_pose(rig, np.zeros(2), rng)
        assert pose[2, 3] == pytest.approx(rig.height_m)
        axis = pose[:3, 2]
        assert math.asin(-axis[2]) == pytest.approx(rig.pitch)
        # image x is horizontal (no roll)
        assert pose[2, 0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InvalidParameterError):
        CameraRig("bad name!", 0.5, 0.5)


def test_sensor_noise_is_seeded_and_depth_dependent() -> None:
    depth = np.zeros((120, 160))
    depth[20:100, 30:130] = 1.0
    depth[50:70, 60:90] = 2.0
    noise = SensorNoise(hole_fraction=0.05, edge_dropout=1.0)
    a = apply_sensor_noise(depth, np.random.default_rng(7), noise)
    b = apply_sensor_noise(depth, np.random.default_rng(7), noise)
    c = apply_sensor_noise(depth, np.random.default_rng(8), noise)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(a[depth == 0] == 0)
    # edges all dropped (edge_dropout = 1): the step between 1 m and 2 m and the border
    assert np.all(a[49:51, 60:90] == 0) and np.all(a[20, 30:130] == 0)
    kept1 = (depth == 1.0) & (a > 0)
    kept2 = (depth == 2.0) & (a > 0)
    assert np.std(a[kept1] - 1.0) == pytest.approx(float(depth_sigma(1.0)), rel=0.15)
    assert np.std(a[kept2] - 2.0) == pytest.approx(float(depth_sigma(2.0)), rel=0.25)
    holes = (depth > 0) & (a == 0)
    assert holes.mean() > 0.05 * (depth > 0).mean()
    with pytest.raises(InvalidParameterError):
        SensorNoise(hole_fraction=1.5)


def test_generate_write_read_round_trip(tmp_path: Path) -> None:
    params = SceneParams(n_objects=(3, 4))
    paths = generate_scenes(None, tmp_path, 2, seed=11, params=params)
    assert [p.name for p in paths] == ["0000_lower.json", "0000_upper.json", "0001_lower.json", "0001_upper.json"]
    assert list_frames(tmp_path) == paths
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]  # no temporaries left
    f = read_frame(paths[0])
    assert f.depth.dtype == np.uint16 and f.depth.shape == (480, 640)
    assert f.intrinsics == DEFAULT_INTRINSICS and f.camera == "lower"
    assert 3 <= len(f.instances) <= 4
    for k, inst in f.instances.items():
        assert inst.visible_pixels == int((f.labels == k).sum())
        assert inst.visible_fraction == pytest.approx(inst.visible_pixels / inst.unoccluded_pixels)
        assert inst.occlusion == occlusion_level(inst.visible_fraction)
    # the same scene seen by the other camera has the same objects and poses
    g = read_frame(paths[1])
    assert [i.object_to_world for i in g.instances.values()] == [i.object_to_world for i in f.instances.values()]
    # writing the read frame again gives the same frame
    again = read_frame(write_frame(f, tmp_path / "copy"))
    np.testing.assert_array_equal(again.depth, f.depth)
    np.testing.assert_array_equal(again.labels, f.labels)
    np.testing.assert_array_equal(again.camera_to_world, f.camera_to_world)
    assert again.instances == f.instances
    doc = json.loads(paths[0].read_text())
    assert doc["format"] == "thor-scene" and doc["depth_unit_m"] == 0.001 and doc["seed"] == 11
    # reading from a PNG path works too
    assert read_frame(tmp_path / "0000_lower_depth.png").scene_id == "0000_lower"


def test_generation_is_deterministic_per_seed(tmp_path: Path) -> None:
    params = SceneParams(n_objects=(2, 3), cameras=(LOWER_CAMERA,))
    a = generate_scenes(None, tmp_path / "a", 1, seed=5, params=params)
    b = generate_scenes(None, tmp_path / "b", 1, seed=5, params=params)
    c = generate_scenes(None, tmp_path / "c", 1, seed=6, params=params)
    da, db, dc = (read_frame(p[0]).depth for p in (a, b, c))
    np.testing.assert_array_equal(da, db)
    assert not np.array_equal(da, dc)


def test_read_frame_rejects_bad_files(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="missing.json"):
        read_frame(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(SceneError, match="bad.json"):
        read_frame(bad)
    ball = make_object("tennis_ball")
    f = render_frame([Placement("ball", ball, _at(ball, (0, 0, 0)))], POSE)
    path = write_frame(f, tmp_path)
    doc = json.loads(path.read_text())
    doc["instances"] = []
    path.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=r"label ids \[1\]"):
        read_frame(path)
    doc["intrinsics"]["width"] = 320
    path.write_text(json.dumps(doc))
    with pytest.raises(SceneError, match="differs from the intrinsics"):
        read_frame(path)


def test_scenes_from_ycb_meshes(ycb_dir: Path, tmp_path: Path) -> None:
    files = [ycb_dir / f"{n}.ply" for n in ("mustard_bottle", "mug", "foam_brick", "tomato_soup_can")]
    params = SceneParams(n_objects=(4, 4), cameras=(UPPER_CAMERA,))
    (path,) = generate_scenes(files, tmp_path, 1, seed=2, params=params)
    f = read_frame(path)
    assert sorted(i.class_name for i in f.instances.values()) == sorted(
        ["mustard_bottle", "mug", "foam_brick", "tomato_soup_can"]
    )
    assert all(i.unoccluded_pixels > 200 for i in f.instances.values())
    assert all(i.source.endswith(".ply") for i in f.instances.values())


@pytest.mark.slow
def test_many_scenes_have_touching_and_occluded_objects(tmp_path: Path) -> None:
    paths = generate_scenes(None, tmp_path, 10, seed=0)
    frames = [read_frame(p) for p in paths]
    levels = {i.occlusion for f in frames for i in f.instances.values()}
    assert levels == {"none", "low", "high"}
    assert any(i.touching for f in frames for i in f.instances.values())
