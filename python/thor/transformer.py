"""A scikit-learn transformer from point clouds to TOPS descriptors (optional convenience).

:class:`TopsTransformer` wraps :func:`thor.descriptor.tops_descriptors` (the TOPS descriptor
of paper Sec. IV-B; diagrams in parallel in Rust, deterministic) so that descriptors can sit in
a :class:`~sklearn.pipeline.Pipeline` and their parameters can be searched with
:class:`~sklearn.model_selection.GridSearchCV` (``topstransformer__sigma1``, ...)::

    model = make_pipeline(TopsTransformer(), MLPClassifier())
    model.fit(train_clouds, train_labels)  # clouds: list of (n_i, 3) arrays, scaled units
    predicted = model.predict(test_clouds)

A sample is a whole variable-size cloud, not a row of features, so sklearn's generic checks
on 2-D arrays do not apply (the tags say so); which checks pass: docs/decisions.md
("TopsTransformer and scikit-learn's estimator checks").
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted

from thor import _tops
from thor._validate import as_cloud, check_int
from thor.descriptor import diagrams_batch, tops_descriptors
from thor.errors import InvalidCloudError, InvalidParameterError, SliceCountError
from thor.params import TopsParams

__all__ = ["Clouds", "TopsTransformer"]

#: What ``fit`` / ``transform`` take: a sequence of (n_i, 3) clouds, or an (m, n, 3) array.
Clouds = Sequence[ArrayLike] | NDArray[Any]

_D = TopsParams()
#: The TopsParams fields, which are also TopsTransformer parameters of the same name.
_PARAM_FIELDS = tuple(f.name for f in fields(TopsParams))
_RANGE_FIELDS = ("pi_birth_range", "pi_pers_range")


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _as_clouds(X: object) -> list[NDArray[np.float64]]:
    """Check ``X`` is a sequence of (n, 3) numeric clouds; C-contiguous float64 copies only if needed.
    Emptiness and NaN/inf are left to the core (its messages name ``clouds[k]`` too)."""
    if isinstance(X, np.ndarray):
        if X.ndim == 2:
            raise InvalidCloudError(
                f"X is one 2-D array of shape {X.shape}: TopsTransformer takes a sequence of (n, 3) "
                f"clouds, one per sample; for a single cloud pass [cloud]"
            )
        if not (X.ndim == 3 or (X.ndim == 1 and X.dtype == object)):
            raise InvalidCloudError(
                f"X has shape {X.shape} and dtype {X.dtype}: expected a sequence of (n, 3) clouds "
                f"(a list, a 1-D object array or an (m, n, 3) array)"
            )
    elif isinstance(X, (str, bytes, Mapping)) or not isinstance(X, Iterable):
        raise InvalidCloudError(f"X is a {type(X).__name__}: expected a sequence of (n, 3) clouds, e.g. a list")
    clouds = []
    for k, cloud in enumerate(X):
        name = f"clouds[{k}]"
        try:
            arr = np.asarray(cloud)
        except (TypeError, ValueError) as e:  # ragged nested lists
            raise InvalidCloudError(f"{name} is not an array of numbers ({e}): expected an (n, 3) array") from e
        clouds.append(as_cloud(arr, name, finite=False))
    return clouds


def _check_nonempty(clouds: Sequence[object]) -> None:
    if not clouds:
        raise InvalidCloudError("X holds no clouds: fit needs at least one (n, 3) cloud")


class TopsTransformer(TransformerMixin, BaseEstimator):  # type: ignore[misc]
    """Point clouds -> TOPS descriptors, as a scikit-learn transformer.

    ``X`` is a sequence (list, tuple, 1-D object array, or an (m, n, 3) array of equal-sized
    clouds) of (n_i, 3) clouds, *already* scaled (metres x ``sigma_s``) and view-normalized
    (:mod:`thor.normalize`).  Errors are thor's (all ``ValueError``):
    :class:`~thor.errors.InvalidCloudError` for ``X`` that is not a sequence of finite, non-empty
    (n, 3) clouds (naming ``clouds[k]``, ``k`` its position in ``X``),
    :class:`~thor.errors.InvalidParameterError` for a bad parameter (raised by :meth:`fit`, never
    by ``__init__`` or ``set_params``), :class:`~thor.errors.GridRangeError` for an object too
    wide for the image grid; ``transform`` before ``fit`` raises ``NotFittedError``.

    Parameters (all keyword-only; stored unchanged, validated by :meth:`fit`):
        n_slices: descriptor length in slices (at most ``thor._tops.MAX_SLICES`` = 1,000), or
            None (default) to learn it in :meth:`fit`.
        sigma_s, sigma1, sigma2, alpha, pi_birth_range, pi_pers_range, pi_pixel_size,
            pi_variance, pi_weight_power, pad_value: the fields of :class:`~thor.params.TopsParams`,
            same meaning and defaults (``sigma_s`` is recorded, never applied to ``X``, so that
            ``params_`` is the complete parameter set).  :meth:`from_params` builds one from a ``TopsParams``.

    Fitted attributes:
        params_: the validated :class:`~thor.params.TopsParams`.
        n_slices_: the descriptor length in slices.
        n_features_out_: ``n_slices_ * params_.pi_size``, the number of output columns (there is
            no ``n_features_in_``: clouds have no fixed feature count).
    """

    params_: TopsParams
    n_slices_: int
    n_features_out_: int

    def __init__(
        self,
        *,
        n_slices: int | None = None,
        sigma_s: float = _D.sigma_s,
        sigma1: float = _D.sigma1,
        sigma2: float = _D.sigma2,
        alpha: float = _D.alpha,
        pi_birth_range: tuple[float, float] = _D.pi_birth_range,
        pi_pers_range: tuple[float, float] = _D.pi_pers_range,
        pi_pixel_size: float = _D.pi_pixel_size,
        pi_variance: float = _D.pi_variance,
        pi_weight_power: float = _D.pi_weight_power,
        pad_value: float = _D.pad_value,
    ) -> None:
        self.n_slices = n_slices
        self.sigma_s = sigma_s
        self.sigma1 = sigma1
        self.sigma2 = sigma2
        self.alpha = alpha
        self.pi_birth_range = pi_birth_range
        self.pi_pers_range = pi_pers_range
        self.pi_pixel_size = pi_pixel_size
        self.pi_variance = pi_variance
        self.pi_weight_power = pi_weight_power
        self.pad_value = pad_value

    @classmethod
    def from_params(cls, params: TopsParams, n_slices: int | None = None) -> TopsTransformer:
        """A transformer with every TOPS parameter taken from ``params`` (e.g. a library's)."""
        if not isinstance(params, TopsParams):
            raise InvalidParameterError(f"params is a {type(params).__name__}: expected a thor.params.TopsParams")
        return cls(n_slices=n_slices, **{name: getattr(params, name) for name in _PARAM_FIELDS})

    def _validated(self) -> tuple[TopsParams, int | None]:
        """The parameters as a TopsParams and the n_slices setting, or InvalidParameterError."""
        # object, not int | None: sklearn stores constructor arguments unchecked, so validate here.
        n: object = self.n_slices
        n_slices: int | None = None
        if n is not None:
            # At most the core's slice limit (no cloud has more): the output stays
            # n_slices x pi_size values per cloud, never an unbounded allocation.
            n_slices = check_int(
                "TopsTransformer", "n_slices", n, lo=1, hi=_tops.MAX_SLICES, what="descriptor length in slices, or None"
            )
        values = {name: getattr(self, name) for name in _PARAM_FIELDS}
        # Type checks TopsParams leaves to float() (which would raise TypeError, not thor's errors).
        for name, value in values.items():
            if name in _RANGE_FIELDS:
                if isinstance(value, (str, bytes)) or not (
                    isinstance(value, (Sequence, np.ndarray)) and len(value) == 2 and all(_is_real(v) for v in value)
                ):
                    raise InvalidParameterError(f"{name} = {value!r}: must be a (low, high) pair of real numbers")
                values[name] = (float(value[0]), float(value[1]))
            elif not _is_real(value):
                raise InvalidParameterError(f"{name} = {value!r}: must be a real number")
            else:
                values[name] = float(value)
        return TopsParams(**values), n_slices

    def _set_fitted(self, params: TopsParams, n_slices: int) -> None:
        self.params_ = params
        self.n_slices_ = n_slices
        self.n_features_out_ = n_slices * params.pi_size

    def fit(self, X: Clouds, y: object = None) -> TopsTransformer:
        """Validate the parameters and the clouds and fix the descriptor length; returns ``self``.

        The descriptor length is the only thing learned: with ``n_slices=None`` ``n_slices_`` is the
        largest slice count among the clouds' diagrams; an explicit ``n_slices`` sizes the
        descriptor for taller objects than ``X`` holds, and a cloud with more slices raises
        :class:`SliceCountError`.  ``y`` is ignored.
        """
        params, n_slices = self._validated()
        clouds = _as_clouds(X)
        _check_nonempty(clouds)
        counts = [len(d) for d in diagrams_batch(clouds, params)]
        if n_slices is None:
            n_slices = max(counts)
        else:
            k = int(np.argmax(counts))
            if counts[k] > n_slices:
                raise SliceCountError(
                    f"clouds[{k}] has {counts[k]} slices but n_slices = {n_slices}: the object is taller "
                    f"(after the alpha rotation) than the descriptor is sized for; raise n_slices, use "
                    f"n_slices=None to learn it, or check the cloud's scale"
                )
        self._set_fitted(params, n_slices)
        return self

    def fit_transform(self, X: Clouds, y: object = None, **fit_params: Any) -> NDArray[np.float64]:
        """``fit(X).transform(X)``, computing the diagrams once."""
        if fit_params:
            raise InvalidParameterError(f"TopsTransformer.fit takes no fit parameters, got {sorted(fit_params)}")
        params, n_slices = self._validated()
        clouds = _as_clouds(X)
        _check_nonempty(clouds)
        out = tops_descriptors(clouds, params, n_slices)
        self._set_fitted(params, out.shape[1] // params.pi_size)
        return out

    def transform(self, X: Clouds) -> NDArray[np.float64]:
        """Descriptors of the clouds: float64 (len(X), n_features_out_), row i from cloud i only.

        Per cloud, the flattened persistence image of each slice, slice after slice, each image in
        C order indexed [birth pixel, persistence pixel]; slices a cloud does not have hold
        ``pad_value``.  Equal to ``tops_descriptors(X, self.params_, self.n_slices_)``; a cloud with
        more than ``n_slices_`` slices raises :class:`SliceCountError`.
        """
        check_is_fitted(self)
        return tops_descriptors(_as_clouds(X), self.params_, self.n_slices_)

    def get_feature_names_out(self, input_features: object = None) -> NDArray[np.object_]:
        """Column names ``slice{s}_b{i}_p{j}``: slice ``s``, birth pixel ``i``, persistence pixel
        ``j`` (pixel 0 at the low end of ``pi_birth_range`` / ``pi_pers_range``), in column order.
        ``input_features`` is accepted for the sklearn API and ignored (inputs are clouds)."""
        check_is_fitted(self)
        nb, npers = self.params_.pi_shape
        return np.asarray(
            [f"slice{s}_b{i}_p{j}" for s in range(self.n_slices_) for i in range(nb) for j in range(npers)],
            dtype=object,
        )

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.input_tags.two_d_array = False  # a sample is a cloud, not a feature row
        tags.input_tags.three_d_array = True  # equal-sized clouds as one (m, n, 3) array
        return tags

    def _more_tags(self) -> dict[str, Any]:  # scikit-learn < 1.6
        return {"X_types": ["3darray"]}
