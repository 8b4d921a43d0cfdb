"""TOPS diagrams, persistence images and descriptors: the Rust core against independent
NumPy / persim oracles, and every bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from persim import PersistenceImager

import thor
from thor import _tops
from thor._validate import as_cloud
from thor.descriptor import (
    align,
    diagrams,
    diagrams_batch,
    persistence_images,
    tops_descriptor,
    tops_descriptors,
)
from thor.errors import (
    GridRangeError,
    InvalidCloudError,
    InvalidFiltrationError,
    InvalidParameterError,
    SliceCountError,
    ThorValueError,
)
from thor.params import TopsParams
from thor.testing.oracles import numpy_diagrams

P = TopsParams()

coords = st.floats(-0.2, 0.2, allow_nan=False, allow_infinity=False)
clouds = arrays(np.float64, st.tuples(st.integers(1, 300), st.just(3)), elements=coords)


def persim_imager(params: TopsParams) -> PersistenceImager:
    """persim set up the way the reference code does: range setters while the default
    pixel size 0.2 is active (padding the range to [-0.025, 0.775]), then the pixel size."""
    pim = PersistenceImager(pixel_size=0.2)
    pim.birth_range = (0.0, 0.75)
    pim.pers_range = (0.0, 0.75)
    pim.pixel_size = params.pi_pixel_size
    pim.kernel_params = {"sigma": [[params.pi_variance, 0.0], [0.0, params.pi_variance]]}
    return pim


def test_persim_grid_is_the_params_grid() -> None:
    pim = persim_imager(P)
    assert pim.resolution == P.pi_shape == (32, 32)
    b, p = P.pixel_edges()
    np.testing.assert_allclose(pim._bpnts, b, atol=1e-15)
    np.testing.assert_allclose(pim._ppnts, p, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(clouds)
def test_persistence_images_equal_persim(points: np.ndarray) -> None:
    dgms = diagrams(points)
    ours = persistence_images(dgms)
    theirs = np.array([persim_imager(P).transform(d, skew=True) for d in dgms])
    assert ours.shape == theirs.shape == (len(dgms), 32, 32)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


def test_persistence_images_equal_persim_for_other_weight_and_grid() -> None:
    params = TopsParams(
        pi_birth_range=(0.0, 1.0), pi_pers_range=(0.0, 0.5), pi_pixel_size=0.05, pi_variance=1e-3, pi_weight_power=2.0
    )
    dgms = diagrams(np.random.default_rng(3).random((500, 3)) * 0.3, params)
    pim = PersistenceImager(
        birth_range=(0.0, 1.0),
        pers_range=(0.0, 0.5),
        pixel_size=0.05,
        weight_params={"n": 2.0},
        kernel_params={"sigma": [[1e-3, 0], [0, 1e-3]]},
    )
    theirs = np.array([pim.transform(d, skew=True) for d in dgms])
    np.testing.assert_allclose(persistence_images(dgms, params), theirs, rtol=0, atol=1e-12)


@settings(max_examples=150, deadline=None)
@given(clouds, st.sampled_from([0.0, math.pi / 4, 1.0]))
def test_rust_diagrams_equal_numpy_reference(points: np.ndarray, alpha: float) -> None:
    params = TopsParams(alpha=alpha)
    ours, ref = diagrams(points, params), numpy_diagrams(points, params)
    assert len(ours) == len(ref)
    for a, b in zip(ours, ref, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(clouds)
def test_union_find_equals_closed_form_through_the_binding(points: np.ndarray) -> None:
    for a, b in zip(diagrams(points, method="closed_form"), diagrams(points, method="union_find"), strict=True):
        np.testing.assert_array_equal(a, b)


def test_closed_form_on_a_constructed_slice() -> None:
    # alpha = 0: one slice, strips at x in [0, .025) and [.05, .075); spans 0.3 and 0.1.
    params = TopsParams(alpha=0.0)
    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.3, 0.05], [0.06, 0.1, 0.0], [0.055, 0.2, 0.0]])
    (d,) = diagrams(pts, params)
    np.testing.assert_allclose(d, [[0.025, 0.325], [0.075, 0.175]])


def test_single_point_single_slice_and_collinear_are_valid() -> None:
    one = tops_descriptor(np.zeros((1, 3)))
    assert one.shape == (1024,) and np.all(one == 0.0)  # persistence 0 -> weight 0
    flat = np.column_stack([np.linspace(0, 0.1, 50), np.linspace(0, 0.2, 50), np.zeros(50)])
    assert len(diagrams(flat, TopsParams(alpha=0.0))) == 1
    line = np.column_stack([np.zeros(40), np.linspace(0, 0.4, 40), np.zeros(40)])
    (d,) = diagrams(line, TopsParams(alpha=0.0))
    np.testing.assert_allclose(d, [[0.025, 0.425]])
    assert tops_descriptor(line, TopsParams(alpha=0.0)).max() > 0


def test_descriptor_pads_to_n_slices_and_stacks_slices_in_order() -> None:
    pts = np.random.default_rng(0).random((2000, 3)) * [0.2, 0.2, 0.3]
    dgms = diagrams(pts)
    n = len(dgms)
    d = tops_descriptor(pts, n_slices=n + 2)
    assert d.shape == ((n + 2) * 1024,)
    np.testing.assert_array_equal(d[: n * 1024], persistence_images(dgms).reshape(-1))
    assert np.all(d[n * 1024 :] == 1.0)
    zero_pad = tops_descriptor(pts, TopsParams(pad_value=0.0), n_slices=n + 2)
    assert np.all(zero_pad[n * 1024 :] == 0.0)
    with pytest.raises(SliceCountError, match=f"has {n} slices but .* n_slices = {n - 1}"):
        tops_descriptor(pts, n_slices=n - 1)


def test_batch_equals_one_by_one() -> None:
    rng = np.random.default_rng(7)
    cl = [rng.random((int(rng.integers(1, 900)), 3)) * 0.3 for _ in range(25)]
    batch = tops_descriptors(cl, n_slices=8)
    single = np.stack([tops_descriptor(c, n_slices=8) for c in cl])
    np.testing.assert_array_equal(batch, single)
    assert tops_descriptors(cl).shape[1] == max(len(diagrams(c)) for c in cl) * 1024
    for a, b in zip(diagrams_batch(cl, method="union_find"), (diagrams(c) for c in cl), strict=True):
        for u, v in zip(a, b, strict=True):
            np.testing.assert_array_equal(u, v)


def test_align_is_first_octant_rotation() -> None:
    pts = np.random.default_rng(2).normal(size=(100, 3))
    a = align(pts)
    np.testing.assert_allclose(a.min(axis=0), 0.0, atol=0)
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    r = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # Open3D get_rotation_matrix_from_xyz([0, -a, 0])
    expect = pts @ r.T
    np.testing.assert_allclose(a, expect - expect.min(axis=0), atol=1e-12)


def test_float32_and_integer_clouds_are_converted_without_surprises() -> None:
    pts = np.random.default_rng(4).random((300, 3)) * 0.3
    np.testing.assert_allclose(
        tops_descriptor(pts.astype(np.float32)), tops_descriptor(pts.astype(np.float32).astype(np.float64))
    )
    assert as_cloud(pts) is pts or np.shares_memory(as_cloud(pts), pts)
    assert tops_descriptor(np.zeros((3, 3), dtype=np.int32)).shape == (1024,)


@pytest.mark.parametrize(
    ("points", "error", "match"),
    [
        (np.zeros((0, 3)), InvalidCloudError, "points is empty"),
        (np.zeros((5, 2)), InvalidCloudError, r"shape \(5, 2\): expected \(n, 3\)"),
        (np.zeros(3), InvalidCloudError, r"shape \(3,\)"),
        (np.zeros((2, 3), dtype=complex), InvalidCloudError, "dtype complex128"),
        (np.array([["a", "b", "c"]]), InvalidCloudError, "dtype <U1"),
        (np.array([[0.0, np.nan, 0.0]]), InvalidCloudError, r"points\[0, 1\] is NaN"),
        (np.array([[0.0, 0.0, 0.0], [np.inf, 0, 0]]), InvalidCloudError, r"points\[1, 0\] is inf"),
    ],
)
def test_bad_clouds_raise_typed_errors_naming_the_input(points: np.ndarray, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        tops_descriptor(points)


def test_batch_errors_name_the_cloud() -> None:
    with pytest.raises(InvalidCloudError, match=r"clouds\[1\] is empty"):
        tops_descriptors([np.zeros((2, 3)), np.zeros((0, 3))])
    with pytest.raises(InvalidCloudError, match=r"clouds\[0\] has shape"):
        diagrams_batch([np.zeros((2, 4))])


def test_wider_than_grid_is_reported_not_dropped() -> None:
    wide = np.column_stack([np.linspace(0, 2.0, 200), np.zeros(200), np.zeros(200)])
    with pytest.raises(GridRangeError, match=r"birth .* outside the image grid pi_birth_range = \(-0.025, 0.775\)"):
        tops_descriptor(wide, TopsParams(alpha=0.0))
    long = np.column_stack([np.zeros(200), np.linspace(0, 1.0, 200), np.zeros(200)])
    with pytest.raises(GridRangeError, match="persistence .* pi_pers_range"):
        tops_descriptor(long, TopsParams(alpha=0.0))
    widened = TopsParams(alpha=0.0, pi_birth_range=(-0.025, 2.075))
    assert tops_descriptor(wide, widened).shape == (84 * 32,)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma1": 0.0}, "sigma1 = 0.0"),
        ({"sigma2": -0.1}, "sigma2 = -0.1"),
        ({"sigma1": math.nan}, "sigma1 = nan"),
        ({"alpha": math.inf}, "alpha = inf"),
        ({"sigma_s": 0}, "sigma_s = 0"),
        ({"pi_pixel_size": 0.03}, "not a whole number of pixels"),
        ({"pi_birth_range": (0.5, 0.1)}, "low < high"),
        ({"pi_variance": 0.0}, "pi_variance"),
        ({"pad_value": math.nan}, "pad_value"),
    ],
)
def test_bad_params_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(InvalidParameterError, match=match):
        TopsParams(**kwargs)


def test_params_round_trip_and_reject_unknown_keys() -> None:
    p = TopsParams(sigma1=0.2, pi_birth_range=(0.0, 1.0))
    assert TopsParams.from_dict(p.to_dict()) == p
    with pytest.raises(InvalidParameterError, match=r"TopsParams: unknown field\(s\) \['sigma3'\]"):
        TopsParams.from_dict({"sigma3": 1.0})


def test_core_rejects_bad_parameters_and_methods_directly() -> None:
    pts = np.zeros((2, 3))
    with pytest.raises(InvalidParameterError, match="sigma2 = 0"):
        _tops.diagrams(pts, sigma2=0.0)
    with pytest.raises(InvalidParameterError, match="method"):
        _tops.diagrams(pts, method="fast")  # type: ignore[arg-type]
    with pytest.raises(InvalidCloudError, match="float64 array of shape"):
        _tops.diagrams([[0.0, 0.0, 0.0]])  # type: ignore[arg-type]
    # Wider than the core's strip limit: the class of any object too wide (GridRangeError).
    with pytest.raises(GridRangeError, match="along x .* max_strips = 100000"):
        _tops.diagrams(np.array([[0.0, 0, 0], [1e15, 0, 0]]), alpha=0.0)
    assert issubclass(InvalidCloudError, ValueError) and issubclass(InvalidCloudError, ThorValueError)


def test_persistence0_binding() -> None:
    # Births 0, 1, 2; edges (0,1)@1.5, (1,2)@3, (0,2)@inf: pairs (1, 1.5), (2, 3).
    pairs, ess = _tops.persistence0(
        np.array([0.0, 1.0, 2.0]), np.array([[0, 1], [1, 2], [0, 2]]), np.array([1.5, 3.0, np.inf])
    )
    np.testing.assert_array_equal(pairs, [[1.0, 1.5], [2.0, 3.0]])
    np.testing.assert_array_equal(ess, [0.0])
    with pytest.raises(InvalidFiltrationError, match="edge 0 .* before its endpoints"):
        _tops.persistence0(np.array([0.0, 2.0]), np.array([[0, 1]]), np.array([1.0]))
    with pytest.raises(InvalidFiltrationError, match="outside 0..2"):
        _tops.persistence0(np.array([0.0, 2.0]), np.array([[0, 7]]), np.array([3.0]))


def test_version_comes_from_cargo() -> None:
    import re
    from pathlib import Path

    cargo = (Path(__file__).resolve().parents[1] / "Cargo.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', cargo, re.M)
    assert version is not None
    assert thor.__version__ == _tops.__version__ == version.group(1)


@pytest.mark.parametrize(
    "cls",
    ["thor.params.TopsParams", "thor.library.classifiers.ClassifierConfig", "thor.synthetic.sensor.SensorNoise"],
)
def test_from_dict_is_strict_about_fields(cls: str) -> None:
    import importlib

    from thor.errors import InvalidParameterError

    module, name = cls.rsplit(".", 1)
    klass = getattr(importlib.import_module(module), name)
    good = klass().to_dict()
    assert klass.from_dict(good) == klass()
    with pytest.raises(InvalidParameterError, match="unknown field"):
        klass.from_dict({**good, "typo": 1})
    first = next(iter(good))
    with pytest.raises(InvalidParameterError, match=f"missing field.*{first}"):
        klass.from_dict({k: v for k, v in good.items() if k != first})
    with pytest.raises(InvalidParameterError, match="expected a mapping"):
        klass.from_dict(["not", "a", "dict"])


@settings(max_examples=40, deadline=None)
@given(
    arrays(
        np.float64,
        st.tuples(st.integers(1, 12), st.just(2)),
        elements=st.floats(-0.3, 1.4, allow_nan=False, allow_infinity=False),
    )
)
def test_lenient_images_of_pairs_outside_the_grid_equal_persim(raw: np.ndarray) -> None:
    # pairs (birth, death) with birth and persistence anywhere in [-0.3, 1.4]: many outside the grid
    dgm = np.column_stack([raw[:, 0], raw[:, 0] + np.abs(raw[:, 1])])
    ours = persistence_images([dgm], strict=False)[0]
    np.testing.assert_allclose(ours, persim_imager(P).transform(dgm, skew=True), rtol=0, atol=1e-12)


def test_a_pair_outside_the_grid_keeps_its_mass_inside_and_strict_still_refuses() -> None:
    dgm = np.array([[0.925, 0.975], [0.1, 0.3]])  # birth 0.925: the cracker box of issue 24
    with pytest.raises(GridRangeError, match="birth 0.925"):
        persistence_images([dgm])
    lenient = persistence_images([dgm], strict=False)[0]
    inside = persistence_images([dgm[1:]])[0]
    np.testing.assert_allclose(lenient, inside, rtol=0, atol=1e-15)  # 0.925: 9 kernel widths past 0.775
    edge = np.array([[0.78, 0.9]])  # just past the edge: about half its mass inside
    img = persistence_images([edge], strict=False)[0]
    assert 0.3 * 0.12 < img.sum() < 0.7 * 0.12
    assert persistence_images([np.array([[0.1, np.inf]])], strict=False)[0].sum() == 0.0
    with pytest.raises(InvalidFiltrationError):
        persistence_images([np.array([[0.1, np.nan]])], strict=False)
