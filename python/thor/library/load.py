"""A loaded, verified library: :class:`Library` (load, verify, predict).

Loading goes through :func:`thor.library.format.load_library` (format, checksums,
trusted model types); nothing in the files is executed.  The format layer cannot tell a
consistent forgery (manifest and sidecar rewritten together) from a real library, so
:class:`Library` then checks that the pieces fit each other before anything is predicted:
every parameter present (``from_dict`` is strict), ``params`` equal to the parameters the
training set was made with, and each model against the manifest -- the estimator the
configured classifier kind makes, constant-feature removal as configured, ``n * pi_size``
input features flowing through every step, and class indices into ``classes`` that agree
with the classes the build recorded for that model.  A library failing any of these would
fail every instance or, worse, answer confidently with the wrong labels.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.calibration import CalibratedClassifierCV
from sklearn.feature_selection import VarianceThreshold
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline

from thor._files import brief
from thor.errors import InvalidParameterError, LibraryFormatError, ThorValueError
from thor.groups import GROUPS
from thor.library.calibration import Calibration
from thor.library.config import LibraryConfig
from thor.library.format import MANIFEST_NAME, load_arrays, load_library, manifest_fingerprint
from thor.library.forward import MlpForward, compile_forward
from thor.library.novelty import MahalanobisStats, unpack_stats
from thor.params import TopsParams

__all__ = ["Library", "ViewExtents"]

_REBUILD = "rebuild the library"


class Library:
    """A loaded, verified library: ``models_[(group, n)]``, the classes, Ns, parameters and
    rule codes.  Load with :meth:`load`; nothing in it executes code from the files."""

    def __init__(
        self,
        path: Path,
        manifest: dict[str, Any],
        models: dict[tuple[str, int], Pipeline],
        arrays: Mapping[str, Mapping[str, NDArray[Any]]] | None = None,
    ) -> None:
        self.path = path
        self.manifest = manifest
        self.models_ = models
        #: the library's array files (relative path -> named arrays; :func:`~thor.library.format.load_arrays`)
        self.arrays_: dict[str, dict[str, NDArray[Any]]] = {k: dict(v) for k, v in (arrays or {}).items()}
        where = f"library {path / MANIFEST_NAME}"
        #: the sha256 naming this library's content (:func:`~thor.library.format.manifest_fingerprint`):
        #: a recognizer's workers load the library again and must find this one
        self.fingerprint: str = manifest_fingerprint(manifest)
        self.classes_: list[str] = list(manifest["classes"])
        self.n_slices_: int = int(manifest["n_slices"])
        try:  # a manifest edited (and rehashed) by hand
            self.params_ = TopsParams.from_dict(manifest["params"])
        except ThorValueError as exc:
            raise LibraryFormatError(f"{where}: 'params': {exc}; rebuild the library") from None
        try:
            self.config_ = LibraryConfig.from_dict(manifest["config"])
        except ThorValueError as exc:
            raise LibraryFormatError(f"{where}: 'config': {exc}; rebuild the library") from None
        self.rule_codes_: dict[str, frozenset[int]] = _rule_codes(manifest["rule_codes"], self.classes_, where)
        self.calibration_: Calibration | None = (
            Calibration.from_dict(manifest["calibration"], where) if "calibration" in manifest else None
        )
        self.view_extents_: ViewExtents | None = (
            _view_extents(manifest["view_extents_mm"], self.classes_, where) if "view_extents_mm" in manifest else None
        )
        _check_metrics(manifest["metrics"], where)
        if self.params_ != self.config_.trainset.tops:
            raise LibraryFormatError(
                f"{where}: manifest 'params' differ from the parameters the training views were made with "
                f"(config.trainset.tops); {_REBUILD}"
            )
        for key in sorted(self.models_):
            self._check_model(key, self.models_[key], where)
        # Compiled once, after the checks: the MLP's forward pass without scikit-learn's
        # per-call validation (see thor.library.forward); None keeps predict_proba.
        self._forward: dict[tuple[str, int], MlpForward | None] = {
            key: compile_forward(model) for key, model in self.models_.items()
        }
        #: per model, the Mahalanobis statistics of its last hidden layer (:mod:`thor.library.novelty`;
        #: empty for a library built without them, which then has no ``distance``)
        self.novelty_: dict[tuple[str, int], MahalanobisStats] = (
            unpack_stats(manifest["novelty"], self.arrays_, self.models_, where) if "novelty" in manifest else {}
        )

    def _check_model(self, key: tuple[str, int], model: Any, where: str) -> None:
        """Raise :class:`LibraryFormatError` unless model ``key`` fits the manifest."""
        group, n = key
        what = f"{where}: model {group}/{n}"
        clf = self.config_.classifier
        final_type = {"mlp": MLPClassifier, "svm": CalibratedClassifierCV}[clf.kind]
        if not isinstance(model, Pipeline) or not model.steps:
            raise LibraryFormatError(f"{what} is a {type(model).__name__}, expected a Pipeline; {_REBUILD}")
        final = model.steps[-1][1]
        if type(final) is not final_type:
            raise LibraryFormatError(
                f"{what} ends in a {type(final).__name__}, but config.classifier.kind is {clf.kind!r} "
                f"({final_type.__name__}); {_REBUILD}"
            )
        removes = any(isinstance(step, VarianceThreshold) for _, step in model.steps[:-1])
        if removes != clf.remove_constant:
            raise LibraryFormatError(
                f"{what} {'removes' if removes else 'keeps'} constant features but config.classifier."
                f"remove_constant is {clf.remove_constant}; {_REBUILD}"
            )
        width = n * self.params_.pi_size
        for name, step in model.steps:
            n_in = getattr(step, "n_features_in_", None)
            if n_in != width:
                raise LibraryFormatError(
                    f"{what}: step {name!r} takes {n_in} features, expected {width} "
                    f"({n} slices x {self.params_.pi_size} pixels"
                    f"{', less the constant features removed' if width != n * self.params_.pi_size else ''}); "
                    f"{_REBUILD}"
                )
            if isinstance(step, VarianceThreshold):
                width = int(np.count_nonzero(step.get_support()))
        classes = np.asarray(getattr(model, "classes_", []))
        n_classes = len(self.classes_)
        if (
            classes.ndim != 1
            or classes.size < 2
            or classes.dtype.kind not in "iu"
            or np.unique(classes).size != classes.size
            or classes.min() < 0
            or classes.max() >= n_classes
        ):
            raise LibraryFormatError(
                f"{what}: its classes {classes.tolist()[:20]} are not distinct indices into the "
                f"{n_classes} library classes; {_REBUILD}"
            )
        recorded = self.manifest["metrics"].get(f"{group}/{n}", {})
        trained = recorded.get("classes_trained") if isinstance(recorded, dict) else None
        if trained is not None and trained != [self.classes_[int(i)] for i in classes]:
            raise LibraryFormatError(
                f"{what} predicts classes {[self.classes_[int(i)] for i in classes][:20]} but the build "
                f"recorded {trained[:20] if isinstance(trained, list) else trained!r}; {_REBUILD}"
            )

    @classmethod
    def load(cls, path: str | Path, *, expected_params: TopsParams | None = None) -> Library:
        """Verify (format, checksums, trusted types) and load the library at ``path``."""
        manifest, models = load_library(
            path, expected_params=expected_params.to_dict() if expected_params is not None else None
        )
        return cls(Path(path), manifest, models, load_arrays(path, manifest))

    def logits(
        self, group: str, n: int, x: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.intp]] | None:
        """Raw logits (k, m) of model (group, n) for descriptors ``x`` (k, n * pi_size) and the
        library class index of each of its m outputs (a two-class logistic model: the logits
        ``[0, z]``); ``None`` for a model without a compiled forward pass (the SVM)."""
        key = (group, int(n))
        forward = self._forward.get(key)
        if forward is None:
            return None
        x = np.asarray(x, dtype=forward.dtype).reshape(-1, n * self.params_.pi_size)
        h = np.asarray(forward.logits(x), dtype=np.float64)
        z = np.concatenate([np.zeros_like(h), h], axis=1) if forward.logistic else h
        return z, self.models_[key].classes_.astype(np.intp)

    def predict_scores(
        self, group: str, n: int, x: NDArray[np.floating], temperature: float = 1.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Class probabilities (k, n_classes) of model (group, n), as :meth:`predict_proba`,
        with the logits divided by ``temperature`` (temperature scaling; 1: the model's own),
        and the model's energy score (k,): ``logsumexp`` of its raw logits (a two-class
        logistic model's logits are ``[0, z]``), large for inputs like the training views.
        ``None`` energy (and no temperature) for a model without a compiled forward pass
        (the SVM)."""
        proba, energy, _, _ = self.model_scores(group, n, x, temperature)
        return proba, energy

    def model_scores(
        self, group: str, n: int, x: NDArray[np.floating], temperature: float = 1.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.float64] | None, NDArray[np.float64]]:
        """:meth:`predict_scores` and, from the same forward pass, the Mahalanobis distance
        (k,) of the last hidden layer (:meth:`thor.library.novelty.MahalanobisStats.distance`;
        ``None`` for a model without statistics) and the probabilities at temperature 1
        (the same array when ``temperature`` is 1)."""
        key = (group, int(n))
        forward = self._forward.get(key)
        if forward is None or key not in self.models_:
            proba = self.predict_proba(group, n, x)
            return proba, None, None, proba
        x = np.asarray(x, dtype=forward.dtype).reshape(-1, n * self.params_.pi_size)
        if not np.isfinite(x).all():
            raise InvalidParameterError(
                f"model {group}/{n} of library {self.path}: the descriptor holds NaN/inf; "
                "persistence images are finite, so check the input"
            )
        hidden, raw = forward.hidden_and_logits(x)
        stats = self.novelty_.get(key)
        distance = None if stats is None else stats.distance(hidden)
        h = np.asarray(raw, dtype=np.float64)
        z = np.concatenate([np.zeros_like(h), h], axis=1) if forward.logistic else h
        top = z.max(axis=1)
        energy = top + np.log(np.exp(z - top[:, None]).sum(axis=1))
        cols = self.models_[key].classes_.astype(int)
        out = np.zeros((x.shape[0], len(self.classes_)))
        out[:, cols] = forward.proba_from_logits(h / temperature)
        own = out
        if temperature != 1.0:
            own = np.zeros_like(out)
            own[:, cols] = forward.proba_from_logits(h.copy())
        return out, np.asarray(energy, dtype=np.float64), distance, own

    def predict_proba(self, group: str, n: int, x: NDArray[np.floating]) -> NDArray[np.float64]:
        """Class probabilities (k, n_classes) from model (group, n) for descriptors
        x (k, n * pi_size); columns follow :attr:`classes_` (0 for classes the model
        never saw)."""
        key = (group, int(n))
        if key not in self.models_:
            raise InvalidParameterError(
                f"no model {group}/{n} in library {self.path}: groups are {list(GROUPS)}, n is 1..{self.n_slices_}"
            )
        model = self.models_[key]
        x = np.asarray(x, dtype=self.config_.classifier.dtype).reshape(-1, n * self.params_.pi_size)
        forward = self._forward[key]
        if forward is not None:
            if not np.isfinite(x).all():
                raise InvalidParameterError(
                    f"model {group}/{n} of library {self.path}: the descriptor holds NaN/inf; "
                    "persistence images are finite, so check the input"
                )
            proba = forward.predict_proba(np.asarray(x, dtype=forward.dtype))
        else:
            proba = model.predict_proba(x)
        out = np.zeros((x.shape[0], len(self.classes_)))
        out[:, model.classes_.astype(int)] = proba
        return out


@dataclass(frozen=True)
class ViewExtents:
    """The sorted box extents (metres, largest first) of every distinct training view of
    every class: ``extents`` (k, 3) and ``owner`` (k,) class indices, sorted by owner."""

    extents: NDArray[np.float64]
    owner: NDArray[np.intp]
    n_classes: int
    #: per class, the longest box diagonal of its views (metres; computed)
    diagonal: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        diagonal = np.zeros(self.n_classes)
        np.maximum.at(diagonal, self.owner, np.linalg.norm(self.extents, axis=1))
        object.__setattr__(self, "diagonal", diagonal)

    def plausible(
        self, observed: NDArray[np.float64], occluded: bool, tolerance: float, margin_m: float
    ) -> NDArray[np.bool_]:
        """Per class, whether an instance whose normalized box has extents ``observed``
        (metres, any order) can be that class, with ``tolerance`` (relative) plus
        ``margin_m`` of slack on every comparison:

        - unoccluded: some training view of the class has about the same sorted extents
          (none larger or smaller by more than the slack);
        - ``occluded``: the largest extent is at most the class's largest view diagonal.
          A visible part can have a *longer* box than the whole view (a box cut on the
          diagonal gets a box along the cut), but never one longer than the object's
          diameter, which the largest view diagonal bounds.
        """
        obs = np.sort(np.asarray(observed, dtype=np.float64))[::-1]
        if occluded:
            within: NDArray[np.bool_] = obs[0] <= self.diagonal * (1.0 + tolerance) + margin_m
            return within
        # |obs - E| <= tolerance E + margin on every axis, for some view E of the class
        fits = (np.abs(obs - self.extents) <= self.extents * tolerance + margin_m).all(axis=1)
        return np.bincount(self.owner[fits], minlength=self.n_classes) > 0


#: Most distinct views one class may list in ``view_extents_mm`` (a 1° sphere has ~41k views).
MAX_VIEW_EXTENTS = 100_000


def _view_extents(doc: object, classes: list[str], where: str) -> ViewExtents:
    """The manifest's ``view_extents_mm``: class name -> list of [a, b, c] integer
    millimetres, a >= b >= c > 0, at most :data:`MAX_VIEW_EXTENTS` per class."""
    if not isinstance(doc, dict) or set(doc) != set(classes):
        raise LibraryFormatError(
            f"{where}: 'view_extents_mm' = {brief(doc)} must map every one of the library's class names to a "
            f"list of [a, b, c] extents in millimetres; {_REBUILD}"
        )
    parts, owner = [], []
    for i, name in enumerate(classes):
        rows = doc[name]
        ok = isinstance(rows, list) and 0 < len(rows) <= MAX_VIEW_EXTENTS
        if ok:
            ok = all(
                isinstance(r, list)
                and len(r) == 3
                and all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= 10**6 for v in r)
                and r[0] >= r[1] >= r[2]
                for r in rows
            )
        if not ok:
            raise LibraryFormatError(
                f"{where}: view_extents_mm[{brief(name)}] = {brief(rows)} must be 1..{MAX_VIEW_EXTENTS} lists "
                f"[a, b, c] of integer millimetres with 10**6 >= a >= b >= c > 0; {_REBUILD}"
            )
        parts.append(np.asarray(rows, dtype=np.float64) / 1000.0)
        owner.append(np.full(len(rows), i, dtype=np.intp))
    return ViewExtents(extents=np.concatenate(parts), owner=np.concatenate(owner), n_classes=len(classes))


def _rule_codes(doc: object, classes: list[str], where: str) -> dict[str, frozenset[int]]:
    """The manifest's ``rule_codes``: class name -> face-relation codes (integers >= 0)."""
    if not isinstance(doc, dict) or set(doc) != set(classes):
        raise LibraryFormatError(
            f"{where}: 'rule_codes' = {brief(doc)} must map every one of the library's class names to a "
            "list of relation codes; rebuild the library"
        )
    out: dict[str, frozenset[int]] = {}
    for name, codes in doc.items():
        if not isinstance(codes, list) or not all(
            isinstance(c, int) and not isinstance(c, bool) and 0 <= c < 2**31 for c in codes
        ):
            raise LibraryFormatError(
                f"{where}: rule_codes[{brief(name)}] = {brief(codes)} must be a list of integer codes >= 0; "
                "rebuild the library"
            )
        out[name] = frozenset(codes)
    return out


def _check_metrics(doc: object, where: str) -> None:
    """The manifest's ``metrics``: model key -> {"heldout_accuracy": None or a fraction, ...}."""
    for key, entry in doc.items() if isinstance(doc, dict) else [("", None)]:
        acc = entry.get("heldout_accuracy") if isinstance(entry, dict) else "<not an object>"
        if acc is not None and (isinstance(acc, bool) or not isinstance(acc, (int, float)) or not 0 <= acc <= 1):
            raise LibraryFormatError(
                f"{where}: metrics[{brief(key)}] = {brief(entry)} must be an object whose heldout_accuracy is "
                "null or a fraction in [0, 1]; rebuild the library"
            )
