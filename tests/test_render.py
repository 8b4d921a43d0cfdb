"""Training views: sphere sampling, camera poses, ray-cast depth, groups, clouds vs geometry."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError
from thor.groups import GROUPS, main_view_axes, view_groups
from thor.synthetic.meshes import load_mesh
from thor.synthetic.procedural import CLASS_NAMES, make_object
from thor.synthetic.render import MeshRaycaster, RayGrid, cast_depth, iter_views, quantize_depth, render_views
from thor.synthetic.views import (
    DEFAULT_INTRINSICS,
    ViewSphere,
    camera_pose_on_sphere,
    sphere_angles,
)

COARSE = ViewSphere(polar_step=math.pi / 6, azimuth_step=math.pi / 6, polar_min=0.0, polar_max=math.pi)


def _union_extent(views: list) -> np.ndarray:
    pts = np.vstack([v.points_object for v in views])
    return pts.max(0) - pts.min(0)


def test_default_sphere_is_the_reference_grid() -> None:
    polar, az = sphere_angles(ViewSphere())
    assert polar.shape == az.shape == (2376,)
    levels = np.degrees(np.unique(polar))
    np.testing.assert_allclose(levels, np.arange(10, 171, 5), atol=1e-9)
    np.testing.assert_allclose(np.degrees(np.unique(az)), np.arange(0, 360, 5), atol=1e-9)


@given(st.floats(0, math.pi), st.floats(0, 2 * math.pi), st.floats(0.1, 3.0))
@settings(max_examples=100, deadline=None)
def test_pose_is_a_rotation_looking_at_the_centre(polar: float, az: float, dist: float) -> None:
    centre = np.array([0.1, -0.2, 0.3])
    pose = camera_pose_on_sphere(polar, az, dist, centre)
    r = pose[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_allclose(pose[:3, 3] + dist * r[:, 2], centre, atol=1e-12)
    # image "down" never points up in the object frame
    assert r[2, 1] <= 1e-12


def test_depth_of_a_box_face_is_exact() -> None:
    box = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    rc = MeshRaycaster(box)
    pose = camera_pose_on_sphere(math.pi / 2, 0.0, 0.5, np.zeros(3))  # on +x, looking at -x
    depth = rc.depth(pose, DEFAULT_INTRINSICS)
    k = DEFAULT_INTRINSICS
    assert depth[int(k.cy), int(k.cx)] == pytest.approx(0.4, abs=1e-6)
    hit = depth > 0
    np.testing.assert_allclose(depth[hit], 0.4, atol=1e-6)  # z-depth, not ray length
    # the face spans 0.2 m at 0.4 m: 0.2 * fx / 0.4 = 262.5 pixels wide
    assert hit.sum(axis=1).max() in (262, 263, 264)


def test_roi_render_equals_full_image_render() -> None:
    mesh = make_object("mug")
    rc = MeshRaycaster(mesh)
    grid = RayGrid(DEFAULT_INTRINSICS)
    for polar, az in [(0.3, 0.0), (1.2, 2.0), (2.8, 4.0)]:
        pose = camera_pose_on_sphere(polar, az, 0.6, rc.centre)
        full, _ = cast_depth(rc.scene, pose, grid)
        np.testing.assert_array_equal(rc.depth(pose, DEFAULT_INTRINSICS), full)


def test_quantize_depth() -> None:
    d = np.array([[0.0, np.nan, 0.4004, 0.4006], [np.inf, -1.0, 70.0, 1.0]])
    q = quantize_depth(d, 0.001)
    assert q.dtype == np.uint16
    np.testing.assert_array_equal(q, [[0, 0, 400, 401], [0, 0, 0, 1000]])
    with pytest.raises(InvalidParameterError):
        quantize_depth(d, 0.0)


@pytest.mark.parametrize("name", CLASS_NAMES)
def test_views_cover_the_procedural_mesh(name: str) -> None:
    mesh = make_object(name)
    views = render_views(mesh, COARSE)
    ext = _union_extent(views)
    np.testing.assert_allclose(ext, mesh.extents, rtol=0.02, atol=0.0015)


def test_points_lie_on_the_surface() -> None:
    mesh = make_object("bottle")
    rc = MeshRaycaster(mesh)
    views = list(iter_views(mesh, COARSE, indices=range(0, 40, 3)))
    pts = np.vstack([v.points_object for v in views]).astype(np.float32)
    dist = rc.scene.compute_distance(o3d.core.Tensor(pts)).numpy()
    # quantization moves a point at most half a unit (0.5 mm) along its ray
    assert dist.max() < 0.0006
    # the camera sits at the view's origin and looks along +z in the cloud's frame
    v = views[1]
    assert np.all(v.points[:, 2] > 0)
    np.testing.assert_allclose(v.camera_position_object + 0.6 * v.camera_direction_object, rc.centre, atol=1e-9)


def test_unquantized_points_are_exact() -> None:
    mesh = make_object("bowl")
    rc = MeshRaycaster(mesh)
    views = list(iter_views(mesh, COARSE, indices=[5, 17, 30], depth_unit=None))
    pts = np.vstack([v.points_object for v in views]).astype(np.float32)
    assert rc.scene.compute_distance(o3d.core.Tensor(pts)).numpy().max() < 2e-5


def test_main_views_from_the_mesh() -> None:
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    # along x: 0.02 m^2, along y: 0.03, along z: 0.06
    assert main_view_axes(box) == {"front": 2, "side": 1, "top": 0}
    axes = main_view_axes(box)
    dirs = np.array(
        [
            [1.0, 0.0, 0.0],  # along x -> top
            [0.0, 0.0, -1.0],  # along z -> front
            [math.cos(0.7), math.sin(0.7), 0.0],  # 40 deg from x, 50 from y: both
            [math.cos(0.6), math.sin(0.6), 0.0],  # 34 / 56 deg: only x
        ]
    )
    assert view_groups(dirs, axes, math.radians(10)) == [
        frozenset({"top"}),
        frozenset({"front"}),
        frozenset({"top", "side"}),
        frozenset({"top"}),
    ]


def test_views_reexports_the_runtime_group_geometry() -> None:
    from thor.synthetic import views

    assert views.GROUPS is GROUPS == ("front", "side", "top")
    assert views.main_view_axes is main_view_axes and views.view_groups is view_groups
    # the rule needs only extents: a bare object with them gives the same axes as the mesh
    box = trimesh.creation.box(extents=[0.3, 0.2, 0.1])
    assert main_view_axes(type("Box", (), {"extents": box.extents})()) == main_view_axes(box)


@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(0, 0.5))
@settings(max_examples=200, deadline=None)
def test_groups_are_the_nearest_axes(d: list[float], overlap: float) -> None:
    v = np.array(d)
    if np.linalg.norm(v) < 1e-3:
        return
    axes = {"front": 1, "side": 0, "top": 2}
    (groups,) = view_groups(v[None], axes, overlap)
    ang = np.arccos(np.clip(np.abs(v / np.linalg.norm(v)), 0, 1))
    names = {1: "front", 0: "side", 2: "top"}
    assert names[int(np.argmin(ang))] in groups
    for k in range(3):
        assert (names[k] in groups) == (ang[k] <= ang.min() + overlap + 1e-9)


def test_reference_band_overlap_on_the_default_sphere() -> None:
    # A mesh whose main views are front = y, side = x, top = z, like the reference's
    # hand-coded YCB frames: top spans polar 10..50 at azimuth 0; front/side overlap at 45.
    mesh = trimesh.creation.box(extents=[0.25, 0.15, 0.3])
    assert main_view_axes(mesh) == {"front": 1, "side": 0, "top": 2}
    sphere = ViewSphere()
    polar, az = sphere_angles(sphere)
    dirs = np.stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)], 1)
    groups = view_groups(dirs, main_view_axes(mesh), sphere.overlap)
    top_at_az0 = sorted(
        round(math.degrees(p)) for p, a, g in zip(polar, az, groups, strict=True) if a == 0 and "top" in g
    )
    assert top_at_az0 == [10, 15, 20, 25, 30, 35, 40, 45, 50, 130, 135, 140, 145, 150, 155, 160, 165, 170]
    equator = {
        round(math.degrees(a)): g for p, a, g in zip(polar, az, groups, strict=True) if abs(p - math.pi / 2) < 1e-9
    }
    assert equator[45] == {"front", "side"} and equator[40] == {"front", "side"}
    assert equator[35] == {"side"} and equator[90] == {"front"}


def test_parallel_backends_match_serial() -> None:
    mesh = make_object("hammer")
    idx = list(range(0, 2376, 97))
    serial = render_views(mesh, indices=idx)
    for backend in ("threads", "processes"):
        par = render_views(mesh, indices=idx, n_jobs=2, backend=backend)
        assert [v.index for v in par] == idx
        for a, b in zip(serial, par, strict=True):
            np.testing.assert_array_equal(a.points, b.points)
            assert a.groups == b.groups


def test_bad_parameters() -> None:
    with pytest.raises(InvalidParameterError, match="polar_step"):
        ViewSphere(polar_step=0.0)
    with pytest.raises(InvalidParameterError, match="polar range"):
        ViewSphere(polar_min=2.0, polar_max=1.0)
    with pytest.raises(InvalidParameterError, match="view index"):
        list(iter_views(make_object("spoon"), COARSE, indices=[10_000]))
    with pytest.raises(InvalidParameterError, match="backend"):
        render_views(make_object("spoon"), COARSE, n_jobs=2, backend="gpu")  # type: ignore[arg-type]


def test_small_camera_intrinsics() -> None:
    k = CameraIntrinsics(fx=100.0, fy=100.0, cx=39.5, cy=29.5, width=80, height=60)
    mesh = make_object("soup_can")
    sphere = ViewSphere(distance_m=0.5)
    (v,) = render_views(mesh, sphere, k, indices=[500])
    assert v.pixels.max() < 80 * 60 and len(v.points) > 50


def test_ycb_views_agree_with_the_mesh(ycb_dir: Path) -> None:
    manifest = {m["name"]: m for m in json.loads((ycb_dir / "manifest.json").read_text())}
    mesh = load_mesh(ycb_dir / "mustard_bottle.ply")
    assert len(mesh.faces) == manifest["mustard_bottle"]["faces"]
    ext = _union_extent(render_views(mesh, COARSE, n_jobs=2))
    np.testing.assert_allclose(ext, mesh.extents, rtol=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mustard_bottle", "mug", "power_drill", "scissors"])
def test_full_default_sphere_agrees_with_ycb_mesh(ycb_dir: Path, name: str) -> None:
    mesh = load_mesh(ycb_dir / f"{name}.ply")
    views = render_views(mesh, ViewSphere(), n_jobs=2)
    assert len(views) == 2376
    ext = _union_extent(views)
    # polar 0/5/175/180 are excluded, so the z extent is seen from >= 10 deg off the pole;
    # 1 mm absolute slack: the 1 mm depth quantization dominates for thin axes (scissors 16 mm)
    np.testing.assert_allclose(ext, mesh.extents, rtol=0.02, atol=0.001)
