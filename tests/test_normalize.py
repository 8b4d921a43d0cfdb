"""View normalization: invariance, camera tracking, exact rectangles, mirroring, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from _views import render_view
from thor.errors import DegenerateCloudError, InvalidCloudError, InvalidParameterError
from thor.normalize import (
    MIN_POINTS,
    NormalizedView,
    min_area_rectangle,
    mirror,
    normalize_view,
)
from thor.preprocess import voxel_downsample
from thor.testing.oracles import hull_candidates_2d, numpy_min_area_rectangle

SIGMA_S = 2.5
#: Views (polar, azimuth) in radians of asymmetric YCB objects used below.
YCB_OBJECTS = ("mustard_bottle", "power_drill", "banana", "hammer", "cracker_box", "mug")
VIEW_ANGLES = ((1.1, 0.7), (0.5, 2.5), (2.0, 4.0))


def anisotropic_cloud(seed: int, n: int = 3000) -> NDArray[np.float64]:
    """A skewed blob with distinct principal spreads (no near-ties)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * [0.05, 0.03, 0.01]
    p[:, 0] += 0.6 * np.abs(p[:, 0])  # skew: the centroid is off the box centre
    return p + [0.0, 0.0, 0.8]


def rigid(rot: NDArray[np.float64], t: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p @ rot.T + t


def check_view_consistent(view: NormalizedView, points: NDArray[np.float64]) -> None:
    """Transform, points, extents and camera agree; R is a proper rotation."""
    rot, t = view.transform[:3, :3], view.transform[:3, 3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(view.points, points @ rot.T + t, atol=1e-12)
    np.testing.assert_allclose(view.points.min(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(view.extents, view.points.max(axis=0), atol=1e-15)
    assert np.linalg.norm(view.camera_direction) == pytest.approx(1.0)
    centre_z = 0.5 * view.extents[2]
    assert view.camera_position[2] <= centre_z + 1e-12  # camera below


# -- invariance -------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    shift=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    pca=st.sampled_from(["hull", "points"]),
)
def test_rigid_motion_invariance_synthetic(seed: int, quat: list[float], shift: list[float], pca: str) -> None:
    points = anisotropic_cloud(seed % 50)
    rot = Rotation.from_quat(quat).as_matrix()
    t = np.asarray(shift)
    base = normalize_view(points, pca=pca)  # type: ignore[arg-type]
    moved = normalize_view(
        rigid(rot, t, points),
        camera_position=t,
        camera_direction=rot[:, 2],
        pca=pca,  # type: ignore[arg-type]
    )
    check_view_consistent(moved, rigid(rot, t, points))
    np.testing.assert_allclose(moved.extents, base.extents, rtol=1e-9)
    np.testing.assert_allclose(moved.points, base.points, atol=1e-9)
    np.testing.assert_allclose(moved.camera_position, base.camera_position, atol=1e-9)
    np.testing.assert_allclose(moved.camera_direction, base.camera_direction, atol=1e-9)


@pytest.fixture(scope="module")
def ycb_views(ycb_dir: Path) -> dict[tuple[str, int], NDArray[np.float64]]:
    """Voxelized (4 mm) YCB views in the camera frame, scaled by σs."""
    out = {}
    for name in YCB_OBJECTS:
        for k, (polar, azimuth) in enumerate(VIEW_ANGLES):
            view = render_view(ycb_dir / f"{name}.ply", polar, azimuth)
            pts, _, _ = voxel_downsample(view.points, 0.004)
            out[(name, k)] = pts * SIGMA_S
    return out


@pytest.mark.shared_data
@pytest.mark.parametrize("pca", ["hull", "points"])
def test_ycb_views_rigid_motion_invariance(ycb_views: dict[tuple[str, int], NDArray[np.float64]], pca: str) -> None:
    """18 YCB views x 5 random rigid motions: extents within 1 % (measured ~1e-15)."""
    rng = np.random.default_rng(7)
    worst_extent = worst_points = 0.0
    for points in ycb_views.values():
        base = normalize_view(points, pca=pca)  # type: ignore[arg-type]
        for _ in range(5):
            rot = Rotation.random(random_state=rng).as_matrix()
            t = rng.uniform(-2, 2, 3)
            moved = normalize_view(rigid(rot, t, points), t, rot[:, 2], pca=pca)  # type: ignore[arg-type]
            check_view_consistent(moved, rigid(rot, t, points))
            rel = np.abs(moved.extents - base.extents) / base.extents
            worst_extent = max(worst_extent, float(rel.max()))
            worst_points = max(worst_points, float(np.abs(moved.points - base.points).max()))
    assert worst_extent < 0.01
    assert worst_extent < 1e-9  # measured: ~1e-15
    assert worst_points < 1e-9  # same normalized cloud, point for point


@pytest.mark.shared_data
def test_ycb_rolled_camera_resampled_extents(ycb_dir: Path) -> None:
    """Rolling the camera about its axis resamples the surface (a new pixel grid); the
    long extent stays within 2 % for elongated objects (measured <= 0.9 %)."""
    for name in ("mustard_bottle", "banana", "hammer"):
        extents = []
        for roll in np.linspace(0.3, 5.0, 4):
            view = render_view(ycb_dir / f"{name}.ply", 1.1, 0.7, roll=roll)
            pts, _, _ = voxel_downsample(view.points, 0.004)
            extents.append(normalize_view(pts * SIGMA_S).extents)
        ext = np.asarray(extents)
        spread = (ext.max(axis=0) - ext.min(axis=0)) / ext.mean(axis=0)
        assert spread[0] < 0.02, (name, spread)


@pytest.mark.shared_data
def test_ycb_views_descriptor_invariance(ycb_views: dict[tuple[str, int], NDArray[np.float64]]) -> None:
    """TOPS descriptors of a view and of its rigidly moved copy agree: max |difference|
    <= 1e-9 (relative to max |value|), measured ~1e-15 (same normalized cloud)."""
    from thor.descriptor import tops_descriptor

    rng = np.random.default_rng(11)
    worst = 0.0
    for points in ycb_views.values():
        base = normalize_view(points)
        d0 = tops_descriptor(base.points)
        for _ in range(3):
            rot = Rotation.random(random_state=rng).as_matrix()
            t = rng.uniform(-2, 2, 3)
            moved = normalize_view(rigid(rot, t, points), t, rot[:, 2])
            d1 = tops_descriptor(moved.points)
            assert d1.shape == d0.shape
            worst = max(worst, float(np.abs(d1 - d0).max() / max(np.abs(d0).max(), 1e-300)))
    assert worst <= 1e-9


# -- camera tracking ----------------------------------------------------------------------


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["mustard_bottle", "power_drill", "banana"])
@pytest.mark.parametrize("pca", ["hull", "points"])
def test_camera_tracked_to_normalized_frame(ycb_dir: Path, name: str, pca: str) -> None:
    """The camera carried through normalization is the true camera: normalizing in the
    world (mesh) frame with the true pose gives the camera-frame result, and every point's
    depth is its distance along the tracked viewing direction."""
    for polar, azimuth in VIEW_ANGLES:
        view = render_view(ycb_dir / f"{name}.ply", polar, azimuth)
        cam = normalize_view(view.points * SIGMA_S, pca=pca)  # type: ignore[arg-type]
        world = normalize_view(
            view.points_world * SIGMA_S,
            view.camera_position * SIGMA_S,
            view.camera_direction,
            pca=pca,  # type: ignore[arg-type]
        )
        np.testing.assert_allclose(world.points, cam.points, atol=1e-9)
        np.testing.assert_allclose(world.camera_position, cam.camera_position, atol=1e-9)
        np.testing.assert_allclose(world.camera_direction, cam.camera_direction, atol=1e-12)
        # Depth along the tracked optical axis = the original depth.
        depth = (cam.points - cam.camera_position) @ cam.camera_direction
        np.testing.assert_allclose(depth, view.points[:, 2] * SIGMA_S, atol=1e-9)
        # The true world camera mapped by the world transform lands on the tracked one.
        true_cam = world.transform @ np.append(view.camera_position * SIGMA_S, 1.0)
        np.testing.assert_allclose(true_cam[:3], world.camera_position, atol=1e-9)
        np.testing.assert_allclose(world.rotation @ view.camera_direction, world.camera_direction, atol=1e-12)
        # The camera is below the cloud and looks up at it.
        assert cam.camera_position[2] < 0.0
        assert cam.camera_direction[2] > 0.0


def test_camera_flip_puts_camera_below() -> None:
    points = anisotropic_cloud(3)
    for cam_z in (-3.0, 3.0):  # a camera on either side of the blob
        view = normalize_view(points, camera_position=(0.0, 0.0, cam_z), camera_direction=(0, 0, 1))
        check_view_consistent(view, points)
        assert view.camera_position[2] < 0.0


# -- structure of the result --------------------------------------------------------------


def test_axes_sorted_and_yz_rectangle_aligned() -> None:
    for seed in range(10):
        view = normalize_view(anisotropic_cloud(seed))
        ext = view.extents
        assert ext[0] > ext[1] > ext[2]
        axis, sides = min_area_rectangle(view.points[:, 1:])
        np.testing.assert_allclose(np.abs(axis), [1.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(sides, ext[1:], rtol=1e-12)


def test_orient_x_puts_centroid_on_positive_side() -> None:
    view = normalize_view(anisotropic_cloud(1))
    assert view.points[:, 0].mean() >= 0.5 * view.extents[0]
    free = normalize_view(anisotropic_cloud(1), orient_x=False)
    np.testing.assert_allclose(free.extents, view.extents, rtol=1e-12)


def test_boundary_flags_follow_points() -> None:
    points = anisotropic_cloud(2)
    flags = np.zeros(points.shape[0], dtype=bool)
    flags[::7] = True
    view = normalize_view(points, boundary=flags)
    np.testing.assert_array_equal(view.boundary, flags)
    assert view.boundary is not flags  # copied, and read-only
    with pytest.raises(ValueError):
        view.points[0, 0] = 1.0


# -- exact minimum-area rectangle ---------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    angle=st.floats(-np.pi, np.pi),
    sides=st.tuples(st.floats(0.1, 10.0), st.floats(0.1, 10.0)),
)
def test_min_area_rectangle_recovers_rotated_rectangle(seed: int, angle: float, sides: tuple[float, float]) -> None:
    rng = np.random.default_rng(seed)
    a, b = sides
    corners = np.array([[0, 0], [a, 0], [a, b], [0, b]], dtype=float)
    inner = rng.uniform([0, 0], [a, b], size=(50, 2))
    pts = np.vstack([corners, inner])
    c, s = np.cos(angle), np.sin(angle)
    pts = pts @ np.array([[c, -s], [s, c]]).T
    axis, got = min_area_rectangle(pts)
    np.testing.assert_allclose(got, sorted([a, b], reverse=True), rtol=1e-9)
    long_dir = np.array([c, s]) if a >= b else np.array([-s, c])
    if abs(a - b) > 1e-6 * max(a, b):
        assert abs(abs(axis @ long_dir) - 1.0) < 1e-9
    assert axis[0] >= 0


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_min_area_rectangle_beats_dense_angle_search(seed: int) -> None:
    pts = np.random.default_rng(seed).normal(size=(40, 2)) * [3.0, 1.0]
    _, sides = min_area_rectangle(pts)
    angles = np.linspace(0, np.pi / 2, 20001)
    u = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    pu, pn = u @ pts.T, n @ pts.T
    areas = (pu.max(1) - pu.min(1)) * (pn.max(1) - pn.min(1))
    best = float(sides[0] * sides[1])
    assert best <= areas.min() * (1 + 1e-12)
    assert best >= areas.min() * (1 - 1e-3)  # the dense search gets close to the optimum


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(65, 2000), shape=st.sampled_from(["disc", "ring", "blob"]))
def test_octagon_filter_keeps_the_hull(seed: int, n: int, shape: str) -> None:
    rng = np.random.default_rng(seed)
    if shape == "disc":
        pts = rng.uniform(-1, 1, size=(n, 2))
    elif shape == "ring":
        t = rng.uniform(0, 2 * np.pi, n)
        pts = np.c_[np.cos(t), 0.3 * np.sin(t)]
    else:
        pts = rng.normal(size=(n, 2)) * [5.0, 0.1]
    kept = hull_candidates_2d(pts)
    full = pts[ConvexHull(pts).vertices]
    reduced = kept[ConvexHull(kept).vertices]
    np.testing.assert_array_equal(lexsorted(full), lexsorted(reduced))


def lexsorted(p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p[np.lexsort(p.T[::-1])]


def test_min_area_rectangle_large_hull() -> None:
    """A 3000-vertex hull (points on an ellipse) goes through the edge blocks."""
    t = np.linspace(0, 2 * np.pi, 3000, endpoint=False)
    c, s = np.cos(0.3), np.sin(0.3)
    pts = np.c_[2.0 * np.cos(t), np.sin(t)] @ np.array([[c, -s], [s, c]]).T
    axis, sides = min_area_rectangle(pts)
    np.testing.assert_allclose(sides, [4.0, 2.0], rtol=1e-5)
    assert abs(axis @ [c, s]) == pytest.approx(1.0, abs=1e-5)


def test_min_area_rectangle_collinear_is_typed() -> None:
    for rect in (min_area_rectangle, numpy_min_area_rectangle):
        with pytest.raises(DegenerateCloudError, match="collinear"):
            rect(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(DegenerateCloudError, match="collinear"):
        min_area_rectangle(np.ones((5, 2)))  # coincident


@pytest.mark.parametrize(
    ("points", "error", "match"),
    [
        (np.array([[0.0, 0.0], [1.0, 0.0], [0.0, np.nan]]), InvalidCloudError, "not finite"),
        (np.array([[0.0, 0.0], [1.0, np.inf], [0.0, 1.0]]), InvalidCloudError, "not finite"),
        (np.zeros((4, 3)), InvalidCloudError, r"shape \(n, 2\)"),
        (np.zeros(4), InvalidCloudError, r"shape \(n, 2\)"),
        (np.zeros((0, 2)), DegenerateCloudError, "collinear"),
    ],
)
def test_min_area_rectangle_bad_input_is_typed(points: NDArray[np.float64], error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        min_area_rectangle(points)


def test_min_area_rectangle_of_a_huge_hull_is_linear() -> None:
    """200k points on a circle are all hull vertices; rotating calipers keep it O(n log n)
    (an O(h^2) edge search would take minutes)."""
    t = np.linspace(0, 2 * np.pi, 200_000, endpoint=False)
    axis, sides = min_area_rectangle(np.c_[np.cos(t), np.sin(t)])
    np.testing.assert_allclose(sides, [2.0, 2.0], rtol=1e-6)
    assert axis[0] >= 0


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(3, 400),
    shape=st.sampled_from(["blob", "disc", "grid", "ring", "view"]),
)
def test_min_area_rectangle_equals_the_numpy_oracle(seed: int, n: int, shape: str) -> None:
    rng = np.random.default_rng(seed)
    if shape == "blob":
        pts = rng.normal(size=(n, 2)) * [3.0, 0.5]
    elif shape == "disc":
        pts = rng.uniform(-1, 1, size=(n, 2))
    elif shape == "grid":  # many collinear and duplicate points, exact ties
        pts = rng.integers(0, 6, size=(n, 2)).astype(np.float64) * 0.004
    elif shape == "ring":
        t = rng.uniform(0, 2 * np.pi, n)
        pts = np.c_[np.cos(t), 0.3 * np.sin(t)] + rng.normal(scale=1e-3, size=(n, 2))
    else:  # the projected hull vertices of a normalized view
        pts = rng.normal(size=(n, 2)) * [0.2, 0.1]
    try:
        want_axis, want = numpy_min_area_rectangle(pts)
    except DegenerateCloudError:
        with pytest.raises(DegenerateCloudError):
            min_area_rectangle(pts)
        return
    axis, got = min_area_rectangle(pts)
    # The rectangle along the returned axis encloses every point with the returned sides,
    # and has the oracle's (minimum) area.
    u = np.array([axis, [-axis[1], axis[0]]])
    proj = pts @ u.T
    np.testing.assert_allclose(np.sort(proj.max(axis=0) - proj.min(axis=0))[::-1], got, rtol=1e-12, atol=1e-15)
    assert got[0] * got[1] == pytest.approx(float(want[0] * want[1]), rel=1e-12, abs=1e-15)
    # Off a lattice, and with more than a triangle (whose acute edges all give twice its
    # area), different rectangles of equal area do not occur: it is the same one.
    if shape != "grid" and len(ConvexHull(pts).vertices) > 3:
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(axis, want_axis, rtol=0, atol=1e-9)


# -- mirroring ------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", ["x", "y", "xy"])
def test_mirror(axis: str) -> None:
    points = anisotropic_cloud(4)
    flags = np.arange(points.shape[0]) % 5 == 0
    view = normalize_view(points, camera_position=(0.1, 0.2, 0.0), boundary=flags)
    m = mirror(view, axis)  # type: ignore[arg-type]
    np.testing.assert_allclose(m.points.min(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(m.extents, view.extents)
    np.testing.assert_array_equal(m.boundary, flags)
    mirrored = [0] if axis == "x" else [1] if axis == "y" else [0, 1]
    for k in range(3):
        if k in mirrored:
            np.testing.assert_allclose(m.points[:, k], view.extents[k] - view.points[:, k], atol=1e-15)
            assert m.camera_direction[k] == -view.camera_direction[k]
        else:
            np.testing.assert_array_equal(m.points[:, k], view.points[:, k])
    # The transform still maps the input cloud and camera onto the mirrored ones.
    homog = np.c_[points, np.ones(points.shape[0])]
    np.testing.assert_allclose((homog @ m.transform.T)[:, :3], m.points, atol=1e-12)
    np.testing.assert_allclose((m.transform @ [0.1, 0.2, 0.0, 1.0])[:3], m.camera_position, atol=1e-12)
    assert np.linalg.det(m.rotation) == pytest.approx(1.0 if axis == "xy" else -1.0)
    twice = mirror(m, axis)  # type: ignore[arg-type]
    np.testing.assert_allclose(twice.points, view.points, atol=1e-15)
    np.testing.assert_allclose(twice.transform, view.transform, atol=1e-15)


def test_mirror_bad_axis() -> None:
    with pytest.raises(InvalidParameterError, match="'z'"):
        mirror(normalize_view(anisotropic_cloud(0)), "z")  # type: ignore[arg-type]


# -- bad input -------------------------------------------------------------------------------

NAME = "instance 7"


def test_empty_cloud() -> None:
    with pytest.raises(InvalidCloudError, match=f"{NAME}.*empty"):
        normalize_view(np.zeros((0, 3)), name=NAME)


@pytest.mark.parametrize("n", [1, 2, MIN_POINTS - 1])
def test_too_few_points(n: int) -> None:
    with pytest.raises(DegenerateCloudError, match=f"{NAME}: {n} points.*at least {MIN_POINTS}"):
        normalize_view(np.random.default_rng(0).normal(size=(n, 3)), name=NAME)


def test_coplanar_points() -> None:
    rng = np.random.default_rng(0)
    plane = np.c_[rng.normal(size=(500, 2)), np.zeros(500)]
    rot = Rotation.random(random_state=1).as_matrix()
    with pytest.raises(DegenerateCloudError, match=f"{NAME}.*coplanar"):
        normalize_view(plane @ rot.T + 1.0, name=NAME)
    # A constant-depth patch: what a fronto-parallel plane in a depth image gives.
    patch = np.c_[rng.uniform(-0.1, 0.1, size=(300, 2)), np.full(300, 0.8)]
    with pytest.raises(DegenerateCloudError, match="coplanar"):
        normalize_view(patch)
    with pytest.raises(DegenerateCloudError, match="coplanar"):
        normalize_view(patch, pca="points")


def test_collinear_and_coincident_points() -> None:
    line = np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateCloudError, match=f"{NAME}.*collinear"):
        normalize_view(line, name=NAME)
    with pytest.raises(DegenerateCloudError, match=f"{NAME}.*collinear"):
        normalize_view(line, pca="points", name=NAME)
    with pytest.raises(DegenerateCloudError, match=f"{NAME}.*coincide"):
        normalize_view(np.ones((10, 3)), name=NAME)


def test_thin_but_not_flat_cloud_is_accepted() -> None:
    rng = np.random.default_rng(0)
    sheet = np.c_[rng.normal(size=(500, 2)), 1e-4 * rng.normal(size=500)]
    view = normalize_view(sheet)
    assert 0 < view.extents[2] < 1e-3


def test_malformed_input() -> None:
    with pytest.raises(InvalidCloudError, match=f"{NAME}.*shape"):
        normalize_view(np.zeros((10, 2)), name=NAME)
    bad = anisotropic_cloud(0)
    bad[3, 1] = np.nan
    with pytest.raises(InvalidCloudError, match=f"{NAME}: 1 of .*NaN"):
        normalize_view(bad, name=NAME)
    good = anisotropic_cloud(0)
    with pytest.raises(InvalidCloudError, match="boundary"):
        normalize_view(good, boundary=np.zeros(3, dtype=bool))
    with pytest.raises(InvalidCloudError, match="boundary"):
        normalize_view(good, boundary=np.zeros(good.shape[0], dtype=np.uint8))
    with pytest.raises(InvalidParameterError, match="zero vector"):
        normalize_view(good, camera_direction=(0, 0, 0))
    with pytest.raises(InvalidParameterError, match="camera_position"):
        normalize_view(good, camera_position=(0, np.inf, 0))
    with pytest.raises(InvalidParameterError, match="flatness_tol"):
        normalize_view(good, flatness_tol=0.0)
    with pytest.raises(InvalidParameterError, match="pca"):
        normalize_view(good, pca="obb")  # type: ignore[arg-type]
