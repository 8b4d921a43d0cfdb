"""Voxel downsampling and radius outlier removal that keep boundary flags; presets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from thor.errors import InvalidCloudError, InvalidParameterError
from thor.preprocess import (
    REAL_SENSOR,
    REFERENCE_REAL_SENSOR,
    SYNTHETIC,
    PreprocessParams,
    main_components,
    preprocess_cloud,
    remove_radius_outliers,
    scale_aware_outlier_params,
    voxel_downsample,
)


def surface_cloud(seed: int, n: int = 20_000) -> NDArray[np.float64]:
    """A dense curved patch ~20 cm across at 0.8 m, like a back-projected object."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.1, 0.1, size=(n, 2))
    z = 0.8 + 2.0 * (xy[:, 0] ** 2 + 0.5 * xy[:, 1] ** 2) + 0.0005 * rng.normal(size=n)
    return np.c_[xy, z]


def lexsorted(p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p[np.lexsort(p.T[::-1])]


def test_voxel_downsample_equals_open3d() -> None:
    points = surface_cloud(0)
    colors = np.random.default_rng(1).uniform(size=points.shape)
    ours, _, our_colors = voxel_downsample(points, 0.003, colors=colors)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.colors = o3d.utility.Vector3dVector(colors)
    ref = pcd.voxel_down_sample(0.003)
    ref_pts, ref_cols = np.asarray(ref.points), np.asarray(ref.colors)
    assert ours.shape == ref_pts.shape
    order_ours, order_ref = np.lexsort(ours.T[::-1]), np.lexsort(ref_pts.T[::-1])
    np.testing.assert_allclose(ours[order_ours], ref_pts[order_ref], atol=1e-12)
    assert our_colors is not None
    np.testing.assert_allclose(our_colors[order_ours], ref_cols[order_ref], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 400),
    voxel=st.floats(0.005, 0.2),
    frac=st.floats(0.0, 1.0),
)
def test_voxel_boundary_any_rule(seed: int, n: int, voxel: float, frac: float) -> None:
    """A voxel yields a boundary point iff it holds one; each flagged input point's voxel
    centroid is flagged (so within voxel*sqrt(3) of it)."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.3, 0.3, size=(n, 3))
    flags = rng.random(n) < frac
    out, out_flags, cols = voxel_downsample(points, voxel, flags)
    assert cols is None and out_flags.shape == (out.shape[0],)
    origin = points.min(axis=0) - 0.5 * voxel
    cell_in = np.floor((points - origin) / voxel).astype(np.int64)
    cells, inverse = np.unique(cell_in, axis=0, return_inverse=True)
    assert cells.shape[0] == out.shape[0]
    expected = np.zeros(cells.shape[0], dtype=bool)
    expected[inverse.reshape(-1)[flags]] = True
    # Output voxels are in lexicographic cell order, as np.unique(axis=0) sorts them.
    np.testing.assert_array_equal(out_flags, expected)
    centroids = np.stack([np.bincount(inverse.reshape(-1), weights=points[:, k]) for k in range(3)], 1)
    centroids /= np.bincount(inverse.reshape(-1))[:, None]
    np.testing.assert_allclose(out, centroids, atol=1e-12)
    assert int(out_flags.sum()) <= int(flags.sum())


def test_radius_outliers_equal_open3d() -> None:
    points, _, _ = voxel_downsample(surface_cloud(2), 0.003)
    rng = np.random.default_rng(3)
    noise = rng.uniform(-0.2, 0.2, size=(200, 3)) + [0, 0, 0.8]
    cloud = np.vstack([points, noise])
    kept, _ = remove_radius_outliers(cloud, 0.015, 30)
    _, ref = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud)).remove_radius_outlier(30, 0.015)
    np.testing.assert_array_equal(kept, np.asarray(ref))
    assert kept.size > 0.9 * points.shape[0]
    assert np.count_nonzero(kept >= points.shape[0]) < 10  # most noise removed


def test_radius_outliers_transfer_boundary() -> None:
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0.0]), -1).reshape(-1, 3) * 0.003
    near = np.array([[0.0315, 0.0, 0.0]])  # 4.5 mm beyond the corner row: an outlier
    far = np.array([[1.0, 1.0, 1.0]])  # isolated: nothing to hand its flag to
    cloud = np.vstack([grid, near, far])
    flags = np.zeros(cloud.shape[0], dtype=bool)
    flags[-2:] = True
    kept, out_flags = remove_radius_outliers(cloud, 0.006, 5, flags)
    assert kept.tolist() == list(range(grid.shape[0]))
    nearest = int(np.argmin(np.linalg.norm(grid - near, axis=1)))
    assert np.flatnonzero(out_flags).tolist() == [nearest]
    _, no_transfer = remove_radius_outliers(cloud, 0.006, 5, flags, transfer_boundary=False)
    assert not no_transfer.any()
    # Kept boundary points keep their flags.
    flags2 = np.zeros(cloud.shape[0], dtype=bool)
    flags2[[0, 55]] = True
    _, f2 = remove_radius_outliers(cloud, 0.006, 5, flags2)
    assert np.flatnonzero(f2).tolist() == [0, 55]


def test_scale_aware_outlier_params() -> None:
    assert scale_aware_outlier_params(0.003) == (pytest.approx(0.015), 30)
    r, n = scale_aware_outlier_params(0.006)
    assert r == pytest.approx(0.03) and n == 30
    # Scale-aware: the same surface at twice the voxel keeps the same fraction.
    base = surface_cloud(4, 40_000)
    fractions = []
    for voxel in (0.003, 0.006):
        pts, _, _ = voxel_downsample(base, voxel)
        radius, count = scale_aware_outlier_params(voxel)
        kept, _ = remove_radius_outliers(pts, radius, count)
        fractions.append(kept.size / pts.shape[0])
    assert min(fractions) > 0.85
    with pytest.raises(InvalidParameterError):
        scale_aware_outlier_params(0.0)


def test_presets_follow_documented_values() -> None:
    assert REAL_SENSOR.voxel_size == 0.003
    assert REAL_SENSOR.outlier_radius == pytest.approx(0.015)
    assert REAL_SENSOR.outlier_min_neighbours == 30
    assert (REFERENCE_REAL_SENSOR.outlier_radius, REFERENCE_REAL_SENSOR.outlier_min_neighbours) == (0.05, 220)
    assert SYNTHETIC.voxel_size == 0.004 and SYNTHETIC.outlier_radius is None
    assert REAL_SENSOR.sigma_s == SYNTHETIC.sigma_s == 2.5
    with pytest.raises(AttributeError):
        REAL_SENSOR.voxel_size = 0.01  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(voxel_size=0.0, outlier_radius=None, outlier_min_neighbours=1), "voxel_size"),
        (dict(voxel_size=0.003, outlier_radius=-1.0, outlier_min_neighbours=1), "outlier_radius"),
        (dict(voxel_size=0.003, outlier_radius=0.01, outlier_min_neighbours=0), "outlier_min_neighbours"),
        (dict(voxel_size=0.003, outlier_radius=0.002, outlier_min_neighbours=5), "smaller than voxel_size"),
        (dict(voxel_size=None, outlier_radius=None, outlier_min_neighbours=1, sigma_s=0.0), "sigma_s"),
    ],
)
def test_params_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        PreprocessParams(**kwargs)  # type: ignore[arg-type]


def test_preprocess_cloud_pipeline_keeps_boundary() -> None:
    points = surface_cloud(5)
    flags = np.abs(points[:, 0]) > 0.098  # two edges of the patch
    colors = np.tile([0.2, 0.4, 0.6], (points.shape[0], 1))
    out = preprocess_cloud(points, REAL_SENSOR, flags, colors, name="instance 2")
    assert out.n_input == points.shape[0]
    assert out.n_input > out.n_voxel >= out.n_inliers == out.points.shape[0]
    assert out.boundary.shape == (out.n_inliers,) and out.colors is not None
    np.testing.assert_allclose(out.colors, np.broadcast_to([0.2, 0.4, 0.6], out.colors.shape), atol=1e-12)
    # Scaled by sigma_s about the origin.
    assert out.points[:, 2].min() == pytest.approx(REAL_SENSOR.sigma_s * points[:, 2].min(), rel=0.01)
    # Every input boundary point has a flagged output point within a voxel diagonal.
    flagged = out.points[out.boundary] / out.sigma_s
    d = np.linalg.norm(points[flags][:, None, :] - flagged[None, :, :], axis=2).min(axis=1)
    assert d.max() <= REAL_SENSOR.voxel_size * np.sqrt(3)  # type: ignore[operator]
    # And no interior point became a boundary point.
    assert np.all(np.abs(flagged[:, 0]) > 0.098 - REAL_SENSOR.voxel_size)  # type: ignore[operator]


def test_preprocess_cloud_takes_unaligned_clouds() -> None:
    # A cloud deserialized from a network frame (a Dask worker's input) need not be aligned.
    points = surface_cloud(6, 4000)
    buf = bytearray(points.nbytes + 1)
    odd = np.frombuffer(buf, dtype=np.float64, count=points.size, offset=1).reshape(points.shape)
    odd[...] = points
    assert not odd.flags.aligned
    a, b = preprocess_cloud(points, REAL_SENSOR), preprocess_cloud(odd, REAL_SENSOR)
    np.testing.assert_array_equal(a.points, b.points)


def test_preprocess_cloud_bad_input() -> None:
    with pytest.raises(InvalidCloudError, match="instance 4: the cloud is empty"):
        preprocess_cloud(np.zeros((0, 3)), REAL_SENSOR, name="instance 4")
    sparse = np.random.default_rng(0).uniform(-1, 1, size=(20, 3))
    with pytest.raises(InvalidCloudError, match="instance 4: radius outlier removal .* removed all 20"):
        preprocess_cloud(sparse, REAL_SENSOR, name="instance 4")
    with pytest.raises(InvalidCloudError, match="NaN"):
        preprocess_cloud(np.full((5, 3), np.nan), REAL_SENSOR)
    with pytest.raises(InvalidCloudError, match="shape"):
        preprocess_cloud(np.zeros((5, 2)), REAL_SENSOR)
    with pytest.raises(InvalidCloudError, match="boundary"):
        preprocess_cloud(np.zeros((5, 3)), SYNTHETIC, boundary=np.zeros(4, dtype=bool))
    with pytest.raises(InvalidCloudError, match="colors"):
        preprocess_cloud(np.zeros((5, 3)), SYNTHETIC, colors=np.zeros((5, 4)))
    with pytest.raises(InvalidParameterError, match="voxel_size"):
        voxel_downsample(np.zeros((5, 3)), -1.0)
    with pytest.raises(InvalidParameterError, match="min_neighbours"):
        remove_radius_outliers(np.zeros((5, 3)), 0.1, 0)


def _patch_and_strip(seed: int) -> tuple[NDArray[np.float64], int]:
    """A voxelized patch at 0.8 m and, ~12 cm behind it, a dense strip of 'mask bleed' 4 voxels wide (returns the
    cloud and the patch's point count)."""
    patch, _, _ = voxel_downsample(surface_cloud(seed, 8000), 0.003)
    gx, gy = np.meshgrid(0.1 + 0.003 * np.arange(4), -0.09 + 0.003 * np.arange(60))
    strip = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, 0.92 + 0.001 * (seed % 7))]  # dense: outliers stay
    return np.vstack([patch, strip]), patch.shape[0]


def test_main_components_drop_a_strip_behind_the_object() -> None:
    cloud, n_patch = _patch_and_strip(7)
    kept = main_components(cloud, 0.009, 0.2)
    np.testing.assert_array_equal(kept, np.arange(n_patch))  # the patch, in order; the strip is gone
    assert main_components(cloud, 0.009, 0.0).size == cloud.shape[0]  # fraction 0 keeps every piece
    two = np.vstack([cloud[:n_patch], cloud[:n_patch] + [0.5, 0, 0]])  # two equal pieces: both kept
    assert main_components(two, 0.009, 0.2).size == 2 * n_patch
    with pytest.raises(InvalidParameterError, match="component radius"):
        main_components(cloud, 0.0, 0.2)
    with pytest.raises(InvalidParameterError, match="min_fraction"):
        main_components(cloud, 0.009, 1.5)
    with pytest.raises(InvalidParameterError, match="component_radius"):
        PreprocessParams(0.003, None, 1, component_radius=-1.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 1.0))
def test_main_components_keep_the_largest_piece_whatever_the_order(seed: int, fraction: float) -> None:
    rng = np.random.default_rng(seed)
    cloud = np.vstack([rng.normal(c, 0.01, size=(int(rng.integers(1, 40)), 3)) for c in rng.uniform(-1, 1, (4, 3))])
    kept = main_components(cloud, 0.02, fraction)
    order = rng.permutation(cloud.shape[0])
    again = order[main_components(cloud[order], 0.02, fraction)]
    assert set(kept.tolist()) == set(again.tolist()) and kept.size >= 1
    assert np.all(np.diff(kept) > 0)


def test_preprocess_cloud_with_components_keeps_flags_of_the_kept_points() -> None:
    cloud, n_patch = _patch_and_strip(8)
    flags = np.zeros(cloud.shape[0], dtype=bool)
    flags[:5] = True
    out = preprocess_cloud(cloud, REAL_SENSOR, flags)
    assert REAL_SENSOR.component_radius == pytest.approx(0.009)
    assert out.points[:, 2].max() / REAL_SENSOR.sigma_s < 0.9  # the strip behind is gone
    assert out.boundary.sum() == 5
    off = preprocess_cloud(cloud, replace(REAL_SENSOR, component_radius=None), flags)
    assert off.points[:, 2].max() / REAL_SENSOR.sigma_s >= 0.92  # the paper's steps keep it
