"""The grid kernels of thor-kernels (thor._tops) against the NumPy/SciPy oracles they replace
(thor.testing.oracles), and every class of bad input they refuse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from thor import _tops
from thor._neighbourhood import local_geometry, neighbour_sums, sym3_eigenvalues, sym3_smallest_eigenvector
from thor.errors import InvalidCloudError, InvalidParameterError
from thor.preprocess import remove_radius_outliers, voxel_downsample
from thor.testing.oracles import (
    numpy_voxel_downsample,
    scipy_nearest_within,
    scipy_offset_moments,
    scipy_pair_sums,
    scipy_radius_counts,
    scipy_radius_pairs,
)


@st.composite
def clouds(draw: st.DrawFn, max_points: int = 200) -> np.ndarray:
    """Continuous clouds in a unit box, clouds on a 0.125 lattice (exact ties at the radius,
    duplicates), or clouds far from the origin."""
    n = draw(st.integers(0, max_points))
    kind = draw(st.sampled_from(["continuous", "lattice", "offset"]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if kind == "lattice":
        return rng.integers(-4, 4, size=(n, 3)).astype(np.float64) * 0.125
    pts = rng.random((n, 3))
    if kind == "offset":
        pts = pts + np.array([1e4, -3e3, 2e2])
    return pts


radii = st.sampled_from([0.125, 0.25, 0.3]) | st.floats(0.05, 0.6)


def csr_rows(offsets: np.ndarray, indices: np.ndarray) -> list[list[int]]:
    return [sorted(indices[offsets[i] : offsets[i + 1]].tolist()) for i in range(offsets.size - 1)]


def pair_rows(pairs: np.ndarray, n: int) -> list[list[int]]:
    rows: list[list[int]] = [[] for _ in range(n)]
    for i, j in pairs.tolist():
        rows[i].append(j)
        rows[j].append(i)
    return [sorted(r) for r in rows]


# --- radius outlier removal -------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(clouds(), radii)
def test_counts_equal_the_kd_tree_counts(pts: np.ndarray, r: float) -> None:
    np.testing.assert_array_equal(_tops.radius_counts(pts, r), scipy_radius_counts(pts, r))


def brute_nearest(targets: np.ndarray, queries: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest target strictly within r (smallest index among equals; -1 if none) and
    whether another target is exactly as near (then a kd-tree may pick either)."""
    d = queries[:, None, :] - targets[None, :, :]
    d2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
    d2 = np.where(d2 < r * r, d2, np.inf)
    if targets.shape[0] == 0:
        return np.full(queries.shape[0], -1), np.zeros(queries.shape[0], dtype=bool)
    best = d2.min(axis=1)
    idx = np.where(np.isfinite(best), d2.argmin(axis=1), -1)
    tie = np.isfinite(best) & ((d2 == best[:, None]).sum(axis=1) > 1)
    return idx, tie


@settings(max_examples=150, deadline=None)
@given(clouds(), radii, st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_kept_sets_and_boundary_transfer_equal_the_oracle(pts: np.ndarray, r: float, k: int, seed: int) -> None:
    flags = np.random.default_rng(seed).random(pts.shape[0]) < 0.3
    kept, out = remove_radius_outliers(pts, r, k, flags)
    keep = scipy_radius_counts(pts, r) >= k
    np.testing.assert_array_equal(kept, np.flatnonzero(keep))
    want = flags[keep].copy()
    lost = flags & ~keep
    if lost.any() and keep.any():
        nearest = scipy_nearest_within(pts[keep], pts[lost], r)
        brute, tie = brute_nearest(pts[keep], pts[lost], r)
        # The kd-tree picks any of equally near points; the kernel the smallest index.
        nearest = np.where(tie, brute, nearest)
        want[nearest[nearest >= 0]] = True
    np.testing.assert_array_equal(out, want)


@settings(max_examples=150, deadline=None)
@given(clouds(), clouds(60), radii)
def test_nearest_within_equals_the_kd_tree_query(targets: np.ndarray, queries: np.ndarray, r: float) -> None:
    got = _tops.nearest_within(targets, queries, r)
    want = scipy_nearest_within(targets, queries, r)
    brute, tie = brute_nearest(targets, queries, r)
    np.testing.assert_array_equal(got, brute)
    np.testing.assert_array_equal(got[~tie], want[~tie])


def test_closed_ball_counts_and_open_ball_transfer_at_exactly_the_radius() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    # d2 = 0.25 <= r2 = 0.25: the point at exactly r counts; so does a duplicate.
    np.testing.assert_array_equal(_tops.radius_counts(pts, 0.5), [2, 2, 2, 0])
    np.testing.assert_array_equal(scipy_radius_counts(pts, 0.5), [2, 2, 2, 0])
    # The transfer (cKDTree's distance_upper_bound) is strict; duplicates go to the smaller index.
    got = _tops.nearest_within(pts[:3], np.array([[1.0, 0.0, 0.0], [0.1, 0.0, 0.0]]), 0.5)
    np.testing.assert_array_equal(got, [-1, 0])


def test_empty_and_single_point_clouds() -> None:
    empty = np.zeros((0, 3))
    assert _tops.radius_counts(empty, 1.0).shape == (0,)
    assert _tops.nearest_within(empty, np.zeros((2, 3)), 1.0).tolist() == [-1, -1]
    offsets, indices, first, second = _tops.radius_graph(empty, 1.0)
    assert offsets.tolist() == [0] and indices.shape == (0,) and first.shape == (0, 3) and second.shape == (0, 6)
    assert _tops.radius_counts(np.ones((1, 3)), 1.0).tolist() == [0]
    kept, flags = remove_radius_outliers(np.ones((1, 3)), 1.0, 1, np.array([True]))
    assert kept.size == 0 and flags.size == 0


def test_a_cloud_spanning_a_million_radii_is_fine_and_beyond_the_grid_is_refused() -> None:
    far = np.array([[0.0, 0.0, 0.0], [1e6, 0.0, 0.0], [1e6 + 0.5, 0.0, 0.0]])
    assert _tops.radius_counts(far, 1.0).tolist() == [0, 1, 1]
    huge = np.array([[0.0, 0.0, 0.0], [1e7, 0.0, 0.0]])
    for call in (
        lambda: _tops.radius_counts(huge, 1.0),
        lambda: _tops.radius_graph(huge, 1.0),
        lambda: _tops.nearest_within(huge, huge, 1.0),
        lambda: remove_radius_outliers(huge, 1.0, 1),
    ):
        with pytest.raises(InvalidParameterError, match="radius .* too small .* use a larger radius"):
            call()


# --- neighbour graph, moments, sums -------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(clouds(), radii)
def test_graph_and_offset_moments_equal_the_oracle(pts: np.ndarray, r: float) -> None:
    offsets, indices, first, second = _tops.radius_graph(pts, r)
    n = pts.shape[0]
    assert csr_rows(offsets, indices) == pair_rows(scipy_radius_pairs(pts, r), n)
    if n == 0:
        assert offsets.tolist() == [0] and first.shape == (0, 3) and second.shape == (0, 6)
        return
    degree, first_ref, second_ref = scipy_offset_moments(pts, r)
    np.testing.assert_array_equal(np.diff(offsets), degree)
    # The oracle's moments about the centroid cancel ~ (extent / r)^2 eps (<= 1e-13 of
    # deg r^2 here, the offsets are in a unit box): the kernel sums offsets directly.
    scale = (degree[:, None] + 1.0) * r * r
    assert (np.abs(first - first_ref) <= 1e-12 * scale * max(1.0, 1.0 / r)).all()
    assert (np.abs(second - second_ref) <= 1e-12 * scale * max(1.0, 1.0 / r) ** 2).all()


@settings(max_examples=150, deadline=None)
@given(clouds(), radii)
def test_moments_without_the_graph_equal_the_graph_and_the_oracle(pts: np.ndarray, r: float) -> None:
    counts, first, second = _tops.radius_moments(pts, r)
    offsets, _, first_g, second_g = _tops.radius_graph(pts, r)
    np.testing.assert_array_equal(counts, np.diff(offsets))  # the same closed balls
    if pts.shape[0] == 0:
        assert first.shape == (0, 3) and second.shape == (0, 6)
        return
    degree, first_ref, second_ref = scipy_offset_moments(pts, r)
    np.testing.assert_array_equal(counts, degree)
    # Half-stencil pair sums run in another order than the graph's rows: rounding only.
    scale = (degree[:, None] + 1.0) * r * r
    assert (np.abs(first - first_g) <= 1e-13 * scale * max(1.0, 1.0 / r)).all()
    assert (np.abs(second - second_g) <= 1e-13 * scale * max(1.0, 1.0 / r) ** 2).all()
    assert (np.abs(first - first_ref) <= 1e-12 * scale * max(1.0, 1.0 / r)).all()
    assert (np.abs(second - second_ref) <= 1e-12 * scale * max(1.0, 1.0 / r) ** 2).all()


@settings(max_examples=100, deadline=None)
@given(clouds(), radii, st.integers(1, 17), st.integers(0, 2**32 - 1))
def test_pair_sums_without_the_graph_equal_the_graph_sums(pts: np.ndarray, r: float, k: int, seed: int) -> None:
    w = np.random.default_rng(seed).normal(size=(pts.shape[0], k))
    got = _tops.radius_sums(pts, r, w)
    assert got.shape == (pts.shape[0], k)
    if pts.shape[0] == 0:
        return
    offsets, indices, _, _ = _tops.radius_graph(pts, r)
    want = _tops.csr_sums(offsets, indices, w)
    ref = scipy_pair_sums(scipy_radius_pairs(pts, r), w)
    scale = np.abs(w).max() * (np.diff(offsets)[:, None] + 1.0)
    assert (np.abs(got - want) <= 1e-13 * scale).all()
    assert (np.abs(got - ref) <= 1e-13 * scale).all()


def test_pair_sums_refuse_mismatched_or_non_finite_weights() -> None:
    pts = np.zeros((4, 3))
    with pytest.raises(InvalidCloudError, match="weights: has 6 values: expected 4 rows"):
        _tops.radius_sums(pts, 1.0, np.zeros((3, 2)))
    bad = np.zeros((4, 2))
    bad[2, 1] = np.nan
    with pytest.raises(InvalidCloudError, match="weights: row 2, column 1 is not finite"):
        _tops.radius_sums(pts, 1.0, bad)
    with pytest.raises(InvalidCloudError, match="weights must be a float64 array"):
        _tops.radius_sums(pts, 1.0, np.zeros((4, 2), dtype=np.float32))  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(clouds(), radii, st.integers(1, 14), st.integers(0, 2**32 - 1))
def test_neighbour_sums_equal_the_sparse_products(pts: np.ndarray, r: float, k: int, seed: int) -> None:
    w = np.random.default_rng(seed).standard_normal((pts.shape[0], k))
    offsets, indices, _, _ = _tops.radius_graph(pts, r)
    got = _tops.csr_sums(offsets, indices, w)
    want = scipy_pair_sums(scipy_radius_pairs(pts, r), w)
    assert got.shape == want.shape
    assert (np.abs(got - want) <= 1e-12 * (np.abs(w).sum(axis=0) + 1.0)).all()
    # Strided weights give the same sums.
    wide = np.repeat(w, 2, axis=1)[:, ::2]
    np.testing.assert_array_equal(_tops.csr_sums(offsets, indices, wide), got)


@settings(max_examples=60, deadline=None)
@given(st.integers(30, 400), st.integers(0, 2**32 - 1))
def test_covariances_and_normals_equal_those_from_the_oracle_moments(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.random((n, 3)) * [0.3, 0.2, 0.05]
    r = 0.06
    geo = local_geometry(pts, np.array([0.1, 0.1, -1.0]), r, 4)

    def covariances(degree: np.ndarray, first: np.ndarray, m2: np.ndarray) -> np.ndarray:
        counts = degree + 1.0
        mean = first / counts[:, None]
        cov6 = m2 / counts[:, None]
        for k, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
            cov6[:, k] -= mean[:, a] * mean[:, b]
        return cov6

    cov6 = covariances(*scipy_offset_moments(pts, r))
    offsets, _, first, m2 = _tops.radius_graph(pts, r)
    got6 = covariances(np.diff(offsets).astype(np.float64), first, m2)
    lam = sym3_eigenvalues(cov6)
    trace = lam.sum(axis=1)
    np.testing.assert_array_equal(geo.counts, np.diff(offsets) + 1)
    # The oracle's moments about the centroid carry ~eps |p - centre|^2 of cancellation.
    oracle_err = 64 * np.finfo(float).eps * float((geo.centred**2).sum(axis=1).max())
    assert (np.abs(got6 - cov6) <= 1e-12 * trace[:, None] + oracle_err).all()
    # Eigenvalues of planar balls (a collinear ball's double zero is ill-conditioned).
    ok = geo.valid
    assert (np.abs(geo.eigenvalues[ok] - lam[ok]) <= 1e-12 * trace[ok, None] + oracle_err).all()
    gap = geo.valid & (lam[:, 1] - lam[:, 0] > 1e-3 * trace) & (lam[:, 1] - lam[:, 0] > 1e6 * oracle_err)
    ref_n = sym3_smallest_eigenvector(cov6, lam[:, 0])[gap]
    assert (np.abs(np.abs(np.einsum("ij,ij->i", geo.normals[gap], ref_n)) - 1.0) <= 1e-9).all()
    # neighbour_sums is the CSR sum of the same graph.
    w = rng.standard_normal((n, 3))
    np.testing.assert_allclose(neighbour_sums(geo, w), scipy_pair_sums(scipy_radius_pairs(pts, r), w), atol=1e-12)


# --- voxel grid ----------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(clouds(300), st.sampled_from([0.125, 0.25, 0.003]) | st.floats(0.01, 0.7), st.integers(0, 2**32 - 1))
def test_voxel_grid_is_bit_identical_to_numpy(pts: np.ndarray, v: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    flags = rng.random(pts.shape[0]) < 0.2
    cols = rng.random((pts.shape[0], 3))
    got = voxel_downsample(pts, v, flags, cols)
    if pts.shape[0] == 0:
        assert got[0].shape == (0, 3) and got[1].shape == (0,) and got[2] is not None and got[2].shape == (0, 3)
        return
    want = numpy_voxel_downsample(pts, v, flags, cols)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2] is not None and want[2] is not None
    np.testing.assert_array_equal(got[2], want[2])
    no_cols = voxel_downsample(pts, v)
    np.testing.assert_array_equal(no_cols[0], want[0])
    assert no_cols[2] is None and not no_cols[1].any()


def test_voxel_grid_beyond_2_to_the_32_cells_is_bit_identical_too() -> None:
    # (2e4)^3 cells: keys no longer pack with the index into one u64.
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.random((500, 3)) * 1e4, rng.random((500, 3))])
    flags = rng.random(1000) < 0.5
    got, want = voxel_downsample(pts, 0.5, flags), numpy_voxel_downsample(pts, 0.5, flags)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_voxel_grid_of_duplicates_one_point_and_too_fine_a_grid() -> None:
    dup = np.array([[0.1, 0.2, 0.3]] * 5)
    pts, flags, _ = voxel_downsample(dup, 0.01, np.array([False, False, True, False, False]))
    np.testing.assert_array_equal(pts, dup[:1])
    assert flags.tolist() == [True]
    with pytest.raises(InvalidParameterError, match="voxel_size = 1e-300: too small for cloud"):
        voxel_downsample(np.array([[0.0, 0.0, 0.0], [1e300, 1e300, 1e300]]), 1e-300)


# --- bad input -------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_points_are_refused_naming_the_input(bad: float) -> None:
    pts = np.zeros((4, 3))
    pts[2, 1] = bad
    for call, name in (
        (lambda: _tops.radius_counts(pts, 1.0, name="instance 3"), "instance 3"),
        (lambda: _tops.radius_graph(pts, 1.0), "points"),
        (lambda: _tops.radius_moments(pts, 1.0, name="view 7"), "view 7"),
        (lambda: _tops.radius_sums(pts, 1.0, np.zeros((4, 1))), "points"),
        (lambda: _tops.nearest_within(pts, np.zeros((1, 3)), 1.0), "targets"),
        (lambda: _tops.nearest_within(np.zeros((1, 3)), pts, 1.0), "queries"),
        (lambda: _tops.voxel_downsample(pts, 0.1), "points"),
    ):
        with pytest.raises(InvalidCloudError, match=f"{name}: point 2 .* drop NaN/inf points"):
            call()


@pytest.mark.parametrize("r", [0.0, -1.0, np.nan, np.inf])
def test_bad_radius_and_voxel_size_are_refused(r: float) -> None:
    pts = np.zeros((3, 3))
    for call in (
        lambda: _tops.radius_counts(pts, r),
        lambda: _tops.radius_graph(pts, r),
        lambda: _tops.radius_moments(pts, r),
        lambda: _tops.radius_sums(pts, r, np.zeros((3, 1))),
        lambda: _tops.nearest_within(pts, pts, r),
    ):
        with pytest.raises(InvalidParameterError, match="radius = .*finite number > 0"):
            call()
    with pytest.raises(InvalidParameterError, match="voxel_size = .*finite number > 0"):
        _tops.voxel_downsample(pts, r)


@pytest.mark.parametrize(
    ("array", "match"),
    [
        (np.zeros((4, 3), dtype=np.float32), "float64 array of shape"),
        (np.zeros((4, 3), dtype=np.int64), "float64 array of shape"),
        (np.zeros((4, 2)), r"shape \(4, 2\)"),
        (np.zeros(12), "float64 array of shape"),
        ([[0.0, 0.0, 0.0]], "float64 array of shape"),
    ],
)
def test_wrong_dtype_or_shape_is_refused(array: object, match: str) -> None:
    for call in (
        lambda: _tops.radius_counts(array, 1.0),  # type: ignore[arg-type]
        lambda: _tops.radius_graph(array, 1.0),  # type: ignore[arg-type]
        lambda: _tops.radius_moments(array, 1.0),  # type: ignore[arg-type]
        lambda: _tops.nearest_within(array, np.zeros((1, 3)), 1.0),  # type: ignore[arg-type]
        lambda: _tops.voxel_downsample(array, 0.1),  # type: ignore[arg-type]
    ):
        with pytest.raises(InvalidCloudError, match=match):
            call()


def test_non_contiguous_points_give_the_same_results() -> None:
    rng = np.random.default_rng(1)
    wide = rng.random((300, 6))
    strided = wide[:, ::2]
    dense = np.ascontiguousarray(strided)
    assert not strided.flags.c_contiguous
    np.testing.assert_array_equal(_tops.radius_counts(strided, 0.2), _tops.radius_counts(dense, 0.2))
    for a, b in zip(_tops.radius_graph(strided, 0.2), _tops.radius_graph(dense, 0.2), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(_tops.radius_moments(strided, 0.2), _tops.radius_moments(dense, 0.2), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(_tops.nearest_within(strided, dense, 0.2), _tops.nearest_within(dense, strided, 0.2))
    for a, b in zip(_tops.voxel_downsample(strided, 0.1)[:2], _tops.voxel_downsample(dense, 0.1)[:2], strict=True):
        np.testing.assert_array_equal(a, b)


def test_malformed_csr_weights_flags_and_colours_are_refused() -> None:
    off = np.array([0, 1, 2])
    idx = np.array([1, 0])
    w = np.ones((2, 3))
    for o, i, ww, match in (
        (np.array([], dtype=np.int64), idx, w, "offsets: is empty"),
        (np.array([0, 2, 1]), idx, w, "offsets: must increase"),
        (np.array([0, -1, 2]), idx, w, "offsets: holds a negative"),
        (off, np.array([1, 2]), w, "indices: holds 2"),
        (off, np.array([1, -1]), w, "indices: holds a value outside"),
        (off.astype(np.float64), idx, w, "offsets must be a 1-D int64 array"),
        (off, idx.astype(np.int32), w, "indices must be a 1-D int64 array"),
        (off, idx, np.ones((3, 3)), "weights: has 9 values"),
        (off, idx, np.ones(2), "weights must be a float64 array of shape"),
        (off, idx, np.ones((2, 3), dtype=np.float32), "weights must be a float64 array of shape"),
    ):
        with pytest.raises(InvalidCloudError, match=match):
            _tops.csr_sums(o, i, ww)
    pts = np.zeros((3, 3))
    with pytest.raises(InvalidCloudError, match="boundary: has 2 flags for 3 points"):
        _tops.voxel_downsample(pts, 0.1, np.zeros(2, dtype=bool))
    with pytest.raises(InvalidCloudError, match="boundary must be a 1-D bool array"):
        _tops.voxel_downsample(pts, 0.1, np.zeros(3))
    with pytest.raises(InvalidCloudError, match="colors: has 2 rows for 3 points"):
        _tops.voxel_downsample(pts, 0.1, None, np.zeros((2, 3)))
    with pytest.raises(InvalidCloudError, match=r"colors has shape \(3, 4\)"):
        _tops.voxel_downsample(pts, 0.1, None, np.zeros((3, 4)))


# --- closed-form eigen-analysis --------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    arrays(np.float64, (8, 3, 3), elements=st.floats(-3, 3, allow_nan=False)),
    st.integers(0, 2),
    st.sampled_from([1.0, 1e-60, 1e60]),
)
def test_sym3_eigen_equals_the_numpy_closed_form(m: np.ndarray, kind: int, unit: float) -> None:
    a = m @ m.transpose(0, 2, 1)  # covariance-like (positive semi-definite)
    if kind == 1:  # rank 1
        a = m[:, 0, :, None] * m[:, 0, None, :]
    elif kind == 2:  # isotropic
        a = np.abs(m[:, 0, 0])[:, None, None] * np.eye(3)
    c6 = np.stack([a[:, 0, 0], a[:, 0, 1], a[:, 0, 2], a[:, 1, 1], a[:, 1, 2], a[:, 2, 2]], axis=1) * unit
    lam, vec = _tops.sym3_eigen(c6)
    ref = sym3_eigenvalues(c6)
    scale = np.abs(c6).max(axis=1)[:, None]
    # Near a repeated eigenvalue acos is ill-conditioned: one ulp of libm against NumPy's
    # acos/cos moves the values by ~sqrt(eps) (the closed form's accuracy there, as in
    # test_faces' comparison with LAPACK); separated eigenvalues agree to 1e-12.
    assert (np.abs(lam - ref) <= 1e-7 * scale).all()
    apart = np.diff(ref, axis=1).min(axis=1) > 1e-2 * scale[:, 0]
    assert (np.abs(lam - ref)[apart] <= 1e-12 * scale[apart]).all()
    ref_v = sym3_smallest_eigenvector(c6, ref[:, 0])
    # The kernel scales each matrix to a unit entry before its cross products, so where the
    # eigenvalues are apart it has a direction wherever the NumPy form has one, and also
    # where the NumPy form's squared cross products underflow (entries ~1e-180).  (With a
    # repeated smallest eigenvalue the direction is undefined and rounding decides.)
    defined = ~np.isnan(ref_v[:, 0])
    both = apart & defined
    assert not np.isnan(vec[both]).any()
    assert (np.abs(np.abs(np.einsum("ij,ij->i", vec[both], ref_v[both])) - 1.0) <= 1e-9).all()
    assert (np.isnan(vec).all(axis=1) | ~np.isnan(vec).any(axis=1)).all()  # undefined: whole rows


def test_sym3_eigen_refuses_non_finite_and_malformed_input() -> None:
    lam, vec = _tops.sym3_eigen(np.zeros((1, 6)))
    assert lam.tolist() == [[0.0, 0.0, 0.0]] and np.isnan(vec).all()
    bad = np.zeros((2, 6))
    bad[1, 3] = np.inf
    with pytest.raises(InvalidCloudError, match="cov6: matrix 1 .* must be finite"):
        _tops.sym3_eigen(bad)
    with pytest.raises(InvalidCloudError, match=r"cov6 has shape \(2, 5\)"):
        _tops.sym3_eigen(np.zeros((2, 5)))
    with pytest.raises(InvalidCloudError, match="cov6 must be a float64 array"):
        _tops.sym3_eigen(np.zeros((2, 6), dtype=np.float32))
    strided = np.arange(24.0).reshape(2, 12)[:, ::2]
    for a, b in zip(_tops.sym3_eigen(strided), _tops.sym3_eigen(np.ascontiguousarray(strided)), strict=True):
        np.testing.assert_array_equal(a, b)
