"""TopsTransformer: equal to tops_descriptors, sklearn's estimator API (clone, get/set_params,
NotFittedError, the applicable estimator checks), thor's typed errors, use in pipelines."""

from __future__ import annotations

import pickle
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import joblib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.typing import NDArray
from sklearn.base import clone
from sklearn.exceptions import NotFittedError, SkipTestWarning
from sklearn.model_selection import GridSearchCV
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.utils import estimator_checks as ec
from sklearn.utils import get_tags

from thor.descriptor import diagrams_batch, persistence_images, tops_descriptors
from thor.errors import (
    GridRangeError,
    InvalidCloudError,
    InvalidParameterError,
    SliceCountError,
    ThorValueError,
)
from thor.params import TopsParams
from thor.transformer import TopsTransformer

P = TopsParams()
PARAM_NAMES = {"n_slices", *asdict(P)}


def random_clouds(seed: int, m: int, height: tuple[float, float] = (0.1, 0.4)) -> list[NDArray[np.float64]]:
    """m clouds of 100-400 points in the first octant, 0.3 wide and deep, of random height."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(m):
        h = rng.uniform(*height)
        out.append(rng.uniform(0.0, 1.0, (int(rng.integers(100, 400)), 3)) * [0.3, 0.3, h])
    return out


TRAIN = random_clouds(0, 6)
TEST = random_clouds(1, 4)


@pytest.fixture(scope="module")
def fitted() -> TopsTransformer:
    return TopsTransformer().fit(TRAIN)


# --- the descriptor itself -------------------------------------------------------------


def test_transform_equals_tops_descriptors(fitted: TopsTransformer) -> None:
    assert fitted.params_ == P
    assert fitted.n_slices_ == max(len(d) for d in diagrams_batch(TRAIN, P))
    assert fitted.n_features_out_ == fitted.n_slices_ * P.pi_size
    out = fitted.transform(TEST)
    assert out.dtype == np.float64 and out.shape == (len(TEST), fitted.n_features_out_)
    np.testing.assert_array_equal(out, tops_descriptors(TEST, P, fitted.n_slices_))
    # n_slices=None in tops_descriptors is the same learned length
    np.testing.assert_array_equal(fitted.transform(TRAIN), tops_descriptors(TRAIN, P))


def test_fit_transform_is_fit_then_transform() -> None:
    t = TopsTransformer(sigma1=0.15, pad_value=0.0)
    out = t.fit_transform(TRAIN, np.arange(len(TRAIN)))
    again = TopsTransformer(sigma1=0.15, pad_value=0.0).fit(TRAIN)
    assert (t.params_, t.n_slices_, t.n_features_out_) == (again.params_, again.n_slices_, again.n_features_out_)
    np.testing.assert_array_equal(out, again.transform(TRAIN))
    np.testing.assert_array_equal(out, tops_descriptors(TRAIN, TopsParams(sigma1=0.15, pad_value=0.0)))


def test_non_default_params_reach_the_descriptor() -> None:
    p = TopsParams(sigma1=0.08, sigma2=0.03, alpha=0.5, pi_variance=4e-4, pi_weight_power=2.0, pad_value=-1.0)
    t = TopsTransformer.from_params(p, n_slices=12).fit(TRAIN)
    assert t.params_ == p and t.n_slices_ == 12
    np.testing.assert_array_equal(t.transform(TEST), tops_descriptors(TEST, p, 12))
    assert t.get_params() == {"n_slices": 12, **asdict(p)}


def test_explicit_n_slices_pads_with_pad_value() -> None:
    t = TopsTransformer(n_slices=20).fit(TRAIN)
    out = t.transform(TEST).reshape(len(TEST), 20, P.pi_size)
    for k, d in enumerate(diagrams_batch(TEST, P)):
        assert np.all(out[k, len(d) :] == P.pad_value)
        np.testing.assert_array_equal(out[k, : len(d)], persistence_images(d, P).reshape(len(d), -1))


def test_array_inputs_equal_list_input(fitted: TopsTransformer) -> None:
    same_size = [c[:100] for c in TEST]
    expected = fitted.transform(same_size)
    np.testing.assert_array_equal(fitted.transform(np.stack(same_size)), expected)  # (m, n, 3)
    obj = np.empty(len(TEST), dtype=object)
    obj[:] = TEST
    np.testing.assert_array_equal(fitted.transform(obj), fitted.transform(TEST))
    np.testing.assert_array_equal(fitted.transform(tuple(TEST)), fitted.transform(TEST))
    as_lists = [c.tolist() for c in TEST]
    np.testing.assert_array_equal(fitted.transform(as_lists), fitted.transform(TEST))


def test_transform_of_no_clouds(fitted: TopsTransformer) -> None:
    assert fitted.transform([]).shape == (0, fitted.n_features_out_)


def test_feature_names(fitted: TopsTransformer) -> None:
    names = fitted.get_feature_names_out()
    assert names.dtype == object and names.shape == (fitted.n_features_out_,)
    nb, npers = P.pi_shape
    assert names[0] == "slice0_b0_p0" and names[1] == "slice0_b0_p1" and names[npers] == "slice0_b1_p0"
    assert names[P.pi_size] == "slice1_b0_p0"
    assert names[-1] == f"slice{fitted.n_slices_ - 1}_b{nb - 1}_p{npers - 1}"
    assert len(set(names)) == len(names)
    # column (s, i, j) is image s at [birth i, persistence j]
    d = diagrams_batch(TEST[:1], P)[0]
    images = persistence_images(d, P)
    row = fitted.transform(TEST[:1])[0]
    s = len(d) - 1
    i, j = np.unravel_index(np.argmax(images[s]), images[s].shape)
    assert images[s, i, j] > 0
    assert row[list(names).index(f"slice{s}_b{i}_p{j}")] == images[s, i, j]
    np.testing.assert_array_equal(fitted.get_feature_names_out(["ignored"]), names)


# --- sklearn API -----------------------------------------------------------------------


def test_get_params_set_params_clone_round_trip(fitted: TopsTransformer) -> None:
    t = TopsTransformer(n_slices=9, sigma1=0.2, pi_birth_range=(0.0, 1.0))
    params = t.get_params()
    assert set(params) == PARAM_NAMES
    assert params["n_slices"] == 9 and params["sigma1"] == 0.2 and params["pi_birth_range"] == (0.0, 1.0)
    assert all(getattr(t, k) is v for k, v in params.items())
    c = clone(t)
    assert c is not t and c.get_params() == params
    assert TopsTransformer(**params).get_params() == params
    u = TopsTransformer()
    assert u.set_params(**params) is u and u.get_params() == params
    assert u.set_params(sigma1=0.05).sigma1 == 0.05 and u.get_params()["sigma1"] == 0.05
    with pytest.raises(ValueError, match="Invalid parameter"):
        u.set_params(sigma3=1.0)
    # a clone of a fitted transformer is unfitted; the original is untouched
    c = clone(fitted)
    assert not hasattr(c, "params_")
    with pytest.raises(NotFittedError):
        c.transform(TEST)
    assert fitted.get_params() == TopsTransformer().get_params() and fitted.n_slices_ > 0


def test_set_params_after_fit_takes_effect_on_refit() -> None:
    t = TopsTransformer().fit(TRAIN)
    t.set_params(sigma1=0.2)
    assert t.params_.sigma1 == P.sigma1  # fitted state is unchanged until refit
    assert t.fit(TRAIN).params_.sigma1 == 0.2


def test_not_fitted_errors() -> None:
    t = TopsTransformer()
    with pytest.raises(NotFittedError, match="not fitted"):
        t.transform(TEST)
    with pytest.raises(NotFittedError):
        t.get_feature_names_out()


def test_fit_returns_self_ignores_y_and_does_not_touch_parameters() -> None:
    t = TopsTransformer(n_slices=None, pi_pers_range=(-0.025, 0.775))
    before = dict(vars(t))
    hashes = {k: joblib.hash(v) for k, v in t.get_params().items()}
    assert t.fit(TRAIN, y=["a"] * len(TRAIN)) is t
    after = vars(t)
    public_new = {k for k in after if k not in before and not k.endswith("_") and not k.startswith("_")}
    assert not public_new
    assert all(after[k] is v for k, v in before.items())
    assert {k: joblib.hash(v) for k, v in t.get_params().items()} == hashes
    assert {k for k in after if k not in before} == {"params_", "n_slices_", "n_features_out_"}


def test_fit_is_idempotent_and_pickles(fitted: TopsTransformer) -> None:
    t = TopsTransformer().fit(TRAIN)
    first = t.transform(TEST)
    np.testing.assert_array_equal(t.fit(TRAIN).transform(TEST), first)
    loaded = pickle.loads(pickle.dumps(fitted))
    assert loaded.params_ == fitted.params_ and loaded.n_slices_ == fitted.n_slices_
    np.testing.assert_array_equal(loaded.transform(TEST), fitted.transform(TEST))


def test_tags_declare_non_tabular_input() -> None:
    tags = get_tags(TopsTransformer())
    assert not tags.input_tags.two_d_array and tags.input_tags.three_d_array
    assert tags.requires_fit and not tags.non_deterministic
    # so the generic (2-D random array) checks are skipped as a whole
    with pytest.warns(SkipTestWarning, match="Can't test estimator TopsTransformer"):
        ec.check_estimator(TopsTransformer())


#: sklearn estimator checks that do not feed 2-D numeric arrays to fit (docs/decisions.md,
#: "TopsTransformer and scikit-learn's estimator checks").
APPLICABLE_CHECKS: list[Callable[[str, Any], None]] = [
    ec.check_estimator_cloneable,
    ec.check_estimator_repr,
    ec.check_estimator_tags_renamed,
    ec.check_valid_tag_types,
    ec.check_mixin_order,
    ec.check_no_attributes_set_in_init,
    ec.check_do_not_raise_errors_in_init_or_set_params,
    ec.check_parameters_default_constructible,
    ec.check_get_params_invariance,
    ec.check_set_params,
    ec.check_transformers_unfitted,
    ec.check_get_feature_names_out_error,
]


@pytest.mark.parametrize("check", APPLICABLE_CHECKS, ids=lambda c: c.__name__)
@pytest.mark.parametrize(
    "estimator", [TopsTransformer(), TopsTransformer(n_slices=8, sigma1=0.2)], ids=["default", "custom"]
)
def test_sklearn_estimator_check(check: Callable[[str, Any], None], estimator: TopsTransformer) -> None:
    check(type(estimator).__name__, estimator)


# --- typed errors ------------------------------------------------------------------------

_nan_cloud = TEST[0].copy()
_nan_cloud[3, 1] = np.nan
_inf_cloud = TEST[0].copy()
_inf_cloud[0, 2] = np.inf

BAD_X = {
    "one 2-D array": TEST[0],
    "a string": "clouds.ply",
    "a dict": {"a": TEST[0]},
    "None": None,
    "a number": 3.0,
    "a 4-D array": np.zeros((2, 2, 5, 3)),
    "a 1-D float array": np.zeros(6),
    "an (n, 2) cloud": [TEST[0], TEST[1][:, :2]],
    "a flat cloud": [TEST[0], TEST[1].ravel()],
    "a cloud of strings": [TEST[0], np.full((4, 3), "x")],
    "a None cloud": [TEST[0], None],
    "a ragged nested list": [TEST[0], [[0.0, 0.1, 0.2], [0.3]]],
    "an empty cloud": [TEST[0], np.zeros((0, 3))],
    "NaN in a cloud": [TEST[0], _nan_cloud],
    "inf in a cloud": [_inf_cloud],
}


@pytest.mark.parametrize("X", BAD_X.values(), ids=BAD_X.keys())
def test_bad_clouds_raise_invalid_cloud_error(X: Any, fitted: TopsTransformer) -> None:
    with pytest.raises(InvalidCloudError):
        TopsTransformer().fit(X)
    with pytest.raises(InvalidCloudError):
        TopsTransformer().fit_transform(X)
    with pytest.raises(InvalidCloudError):
        fitted.transform(X)


def test_bad_cloud_messages_name_the_cloud(fitted: TopsTransformer) -> None:
    with pytest.raises(InvalidCloudError, match=r"clouds\[1\]\[3, 1\] is NaN"):
        fitted.transform([TEST[0], _nan_cloud])
    with pytest.raises(InvalidCloudError, match=r"clouds\[1\] has shape \(\d+, 2\)"):
        fitted.transform([TEST[0], TEST[1][:, :2]])
    with pytest.raises(InvalidCloudError, match=r"one 2-D array.*\[cloud\]"):
        fitted.transform(TEST[0])


def test_fit_needs_a_cloud() -> None:
    with pytest.raises(InvalidCloudError, match="no clouds"):
        TopsTransformer().fit([])
    with pytest.raises(InvalidCloudError, match="no clouds"):
        TopsTransformer(n_slices=3).fit_transform([])


BAD_PARAMS: dict[str, dict[str, Any]] = {
    "sigma1=-1": {"sigma1": -1},
    "sigma2=0": {"sigma2": 0.0},
    "sigma_s=inf": {"sigma_s": np.inf},
    "alpha=nan": {"alpha": np.nan},
    "alpha=None": {"alpha": None},
    "sigma1='0.1'": {"sigma1": "0.1"},
    "sigma1=True": {"sigma1": True},
    "pi_pixel_size not dividing the range": {"pi_pixel_size": 0.03},
    "pi_variance=0": {"pi_variance": 0.0},
    "pi_weight_power=-1": {"pi_weight_power": -1.0},
    "pi_weight_power='x'": {"pi_weight_power": "x"},
    "pad_value=inf": {"pad_value": np.inf},
    "pad_value=None": {"pad_value": None},
    "pi_birth_range reversed": {"pi_birth_range": (0.775, -0.025)},
    "pi_birth_range a number": {"pi_birth_range": 3},
    "pi_pers_range of strings": {"pi_pers_range": ("0", "1")},
    "pi_pers_range a string": {"pi_pers_range": "ab"},
    "pi_pers_range of three": {"pi_pers_range": (0.0, 0.5, 1.0)},
    "n_slices=0": {"n_slices": 0},
    "n_slices=2.5": {"n_slices": 2.5},
    "n_slices=True": {"n_slices": True},
    "n_slices='3'": {"n_slices": "3"},
    # Beyond the core's slice limit: the output would be n_slices x 1024 values per cloud.
    "n_slices=1e6": {"n_slices": 10**6},
    "n_slices=10**5000": {"n_slices": 10**5000},
}


@pytest.mark.parametrize("params", BAD_PARAMS.values(), ids=BAD_PARAMS.keys())
def test_bad_parameters_raise_at_fit_not_before(params: dict[str, Any]) -> None:
    t = TopsTransformer(**params)  # sklearn: no validation in __init__ ...
    TopsTransformer().set_params(**params)  # ... nor in set_params
    with pytest.raises(InvalidParameterError):
        t.fit(TRAIN)
    with pytest.raises(InvalidParameterError):
        t.fit_transform(TRAIN)
    assert not hasattr(t, "params_")


def test_from_params_needs_tops_params() -> None:
    with pytest.raises(InvalidParameterError, match="TopsParams"):
        TopsTransformer.from_params({"sigma1": 0.1})  # type: ignore[arg-type]


def test_numpy_scalars_and_lists_are_accepted() -> None:
    birth_range = [-0.025, 0.775]
    t = TopsTransformer(n_slices=np.int64(9), sigma1=np.float64(0.1), pi_birth_range=birth_range)  # type: ignore[arg-type]
    assert t.fit(TRAIN).n_slices_ == 9 and t.params_ == P
    assert t.pi_birth_range is birth_range  # type: ignore[comparison-overlap]  # kept as given


def test_taller_cloud_than_n_slices_raises_slice_count_error(fitted: TopsTransformer) -> None:
    tall = random_clouds(2, 1, height=(0.65, 0.7))[0]  # taller than TRAIN, still inside the grid
    with pytest.raises(SliceCountError, match=r"clouds\[1\] has \d+ slices"):
        fitted.transform([TEST[0], tall])
    with pytest.raises(SliceCountError, match=r"clouds\[2\] has \d+ slices but n_slices = 2"):
        TopsTransformer(n_slices=2).fit([TEST[0], TEST[1], tall])
    with pytest.raises(SliceCountError):
        TopsTransformer(n_slices=2).fit_transform([tall])
    n = len(diagrams_batch([tall], P)[0])
    assert TopsTransformer(n_slices=n).fit(TRAIN).transform([tall]).shape == (1, n * P.pi_size)


def test_too_wide_cloud_raises_grid_range_error(fitted: TopsTransformer) -> None:
    wide = TEST[0] * [1.0, 10.0, 1.0]  # y is untouched by the alpha rotation
    with pytest.raises(GridRangeError):
        fitted.transform([wide])
    assert issubclass(GridRangeError, ThorValueError)


# --- pipelines ---------------------------------------------------------------------------


def toy_problem(seed: int, per_class: int) -> tuple[list[NDArray[np.float64]], NDArray[np.int64]]:
    """Class 0: short boxes; class 1: tall boxes (more slices)."""
    clouds = random_clouds(seed, per_class, height=(0.1, 0.15)) + random_clouds(seed + 1, per_class, (0.5, 0.55))
    return clouds, np.repeat(np.arange(2), per_class)


def test_pipeline_with_classifier() -> None:
    X_train, y_train = toy_problem(10, 6)
    X_test, y_test = toy_problem(20, 3)
    # n_slices fixed: a test box may be a slice taller than every training box
    model = make_pipeline(TopsTransformer(n_slices=8), KNeighborsClassifier(n_neighbors=1))
    assert model.fit(X_train, y_train) is model
    predicted = model.predict(X_test)
    assert predicted.shape == (len(X_test),)
    np.testing.assert_array_equal(predicted, y_test)
    step = model.named_steps["topstransformer"]
    assert model[:-1].transform(X_test).shape == (len(X_test), step.n_features_out_)
    np.testing.assert_array_equal(model[:-1].get_feature_names_out(), step.get_feature_names_out())


def test_grid_search_over_tops_parameters() -> None:
    X, y = toy_problem(30, 4)
    search = GridSearchCV(
        make_pipeline(TopsTransformer(n_slices=8), KNeighborsClassifier(n_neighbors=1)),
        {"topstransformer__sigma1": [0.1, 0.2]},
        cv=2,
    )
    search.fit(X, y)
    assert search.best_estimator_.named_steps["topstransformer"].params_.sigma1 in (0.1, 0.2)
    assert search.predict(X).shape == (len(X),)


# --- properties --------------------------------------------------------------------------

_coord = st.floats(0.0, 0.3, allow_nan=False, allow_infinity=False)
_cloud = arrays(np.float64, st.tuples(st.integers(1, 60), st.just(3)), elements=_coord)


@settings(max_examples=40, deadline=None)
@given(clouds=st.lists(_cloud, min_size=1, max_size=5), data=st.data())
def test_transform_is_deterministic_and_row_wise(clouds: list[NDArray[np.float64]], data: st.DataObject) -> None:
    t = TopsTransformer(n_slices=5).fit(clouds)  # 5 slices hold any cloud 0.3 high and wide
    full = t.transform(clouds)
    np.testing.assert_array_equal(t.transform(clouds), full)
    np.testing.assert_array_equal(TopsTransformer(n_slices=5).fit_transform(clouds), full)
    idx = data.draw(st.lists(st.integers(0, len(clouds) - 1), max_size=6), label="subset")
    sub = t.transform([clouds[i] for i in idx])
    assert sub.shape == (len(idx), t.n_features_out_)
    np.testing.assert_array_equal(sub, full[idx])
