"""The classifiers of a library: an MLP and a calibrated RBF SVM (paper Sec. VI-A3), as
scikit-learn pipelines built from one typed config (:class:`ClassifierConfig`).

The MLP is scikit-learn's ``MLPClassifier`` with the paper's layer sizes (512-256-128-64),
ReLU, softmax output with cross-entropy and Adam.  Unlike the paper's it has no batch
normalization and no dropout (an L2 penalty ``alpha`` regularizes instead), one constant
learning rate (default 1e-3), early stopping on a held-out ``validation_fraction`` of the
training samples (``patience`` epochs, at most ``max_epochs`` = 40) and batch 256.
The SVM is the reference's: standardize, RBF ``SVC(gamma='auto')`` inside
``CalibratedClassifierCV(cv=3)`` (Platt scaling, ``method='sigmoid'``).  Both optionally
drop constant features first (``remove_constant``: variance at most ``constant_variance`` =
1e-12, i.e. pixels that only ever see a Gaussian tail).
Why each difference: docs/decisions.md ("The MLP in scikit-learn").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from sklearn.calibration import CalibratedClassifierCV
from sklearn.feature_selection import VarianceThreshold
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from thor._validate import check_choice, check_fields, check_int, check_number
from thor.errors import InvalidParameterError

__all__ = ["ClassifierConfig", "make_classifier"]


@dataclass(frozen=True)
class ClassifierConfig:
    """Kind and hyperparameters of the library's classifiers (see the module docstring)."""

    kind: Literal["mlp", "svm"] = "mlp"
    hidden_layers: tuple[int, ...] = (512, 256, 128, 64)
    alpha: float = 1e-4
    learning_rate: float = 1e-3
    batch_size: int = 256
    max_epochs: int = 40
    patience: int = 5
    validation_fraction: float = 0.1
    svm_c: float = 1.0
    svm_gamma: str | float = "auto"
    calibration_cv: int = 3
    remove_constant: bool = True
    constant_variance: float = 1e-12

    @property
    def dtype(self) -> type[np.floating]:
        """Feature dtype: float32 for the MLP; float64 for the SVM, whose scaler divides
        by standard deviations that underflow in float32 (Gaussian tails of ~1e-45)."""
        return np.float32 if self.kind == "mlp" else np.float64

    def __post_init__(self) -> None:
        owner = "ClassifierConfig"
        check_choice(owner, "kind", self.kind, ("mlp", "svm"))
        try:
            layers = tuple(check_int(owner, "hidden_layers", h, lo=1) for h in self.hidden_layers)
        except TypeError:
            layers = ()
        if not layers:
            raise InvalidParameterError(
                f"{owner}.hidden_layers = {self.hidden_layers!r}: need one or more positive sizes"
            )
        object.__setattr__(self, "hidden_layers", layers)
        for name in ("alpha", "learning_rate", "svm_c"):
            check_number(owner, name, getattr(self, name), lo=0, lo_open=True)
        for name, lo in (("batch_size", 1), ("max_epochs", 1), ("patience", 1), ("calibration_cv", 2)):
            check_int(owner, name, getattr(self, name), lo=lo)
        check_number(owner, "constant_variance", self.constant_variance, lo=0)
        check_number(owner, "validation_fraction", self.validation_fraction, lo=0, hi=1, lo_open=True, hi_open=True)
        if isinstance(self.svm_gamma, str):
            check_choice(owner, "svm_gamma", self.svm_gamma, ("auto", "scale"))
        else:
            check_number(owner, "svm_gamma", self.svm_gamma, lo=0, lo_open=True)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        d = asdict(self)
        d["hidden_layers"] = list(self.hidden_layers)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClassifierConfig:
        """Inverse of :meth:`to_dict`; every field is required and unknown keys are an error."""
        return cls(**check_fields(cls, data))


def make_classifier(config: ClassifierConfig, random_state: int) -> Pipeline:
    """An unfitted pipeline for ``config``; deterministic for a given ``random_state``."""
    steps: list[tuple[str, Any]] = []
    if config.remove_constant:
        steps.append(("constant", VarianceThreshold(config.constant_variance)))
    if config.kind == "mlp":
        steps.append(
            (
                "mlp",
                MLPClassifier(
                    hidden_layer_sizes=config.hidden_layers,
                    activation="relu",
                    solver="adam",
                    alpha=config.alpha,
                    batch_size=config.batch_size,
                    learning_rate_init=config.learning_rate,
                    max_iter=config.max_epochs,
                    early_stopping=True,
                    validation_fraction=config.validation_fraction,
                    n_iter_no_change=config.patience,
                    random_state=random_state,
                ),
            )
        )
    else:
        steps.append(("scale", StandardScaler()))
        steps.append(
            (
                "svm",
                CalibratedClassifierCV(
                    SVC(kernel="rbf", C=config.svm_c, gamma=config.svm_gamma, random_state=random_state),
                    method="sigmoid",
                    cv=config.calibration_cv,
                ),
            )
        )
    return Pipeline(steps)
