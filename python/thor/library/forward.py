"""The MLP forward pass over a loaded model's stored weights (recognition's classify stage).

:class:`MlpForward` is compiled once per model when a library loads: the constant-feature
removal of the pipeline's ``VarianceThreshold`` becomes an index gather of the input
columns, then one matmul, bias and ReLU per layer in the weights' own dtype (float32 for
the MLP; scikit-learn keeps the training dtype), then the output activation (softmax, or
the logistic of a two-class model).  The operations are the ones
``MLPClassifier._forward_pass_fast`` performs in the same order, so the probabilities agree
with ``predict_proba`` to float32 rounding (tested to 1e-6 on every stored model of a built
library).  Pipelines of any other shape (the SVM, a custom step) keep ``predict_proba``:
:func:`compile_forward` returns ``None`` for them.
Measurements: docs/decisions.md ("MLP forward pass without scikit-learn's validation").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.feature_selection import VarianceThreshold
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline

__all__ = ["MlpForward", "compile_forward"]


@dataclass(frozen=True, eq=False)
class MlpForward:
    """One model's forward pass: ``support`` (k,) input columns kept (``None``: all),
    ``weights`` / ``biases`` per layer (read-only, the model's dtype), ``logistic`` for
    a two-class model's single sigmoid output."""

    support: NDArray[np.intp] | None
    weights: tuple[NDArray[np.floating], ...]
    biases: tuple[NDArray[np.floating], ...]
    logistic: bool

    def __post_init__(self) -> None:
        for arr in (*self.weights, *self.biases, *(() if self.support is None else (self.support,))):
            arr.setflags(write=False)

    @property
    def dtype(self) -> np.dtype[np.floating]:
        """The dtype the products are computed in (the first layer's)."""
        return self.weights[0].dtype

    def logits(self, x: NDArray[np.floating]) -> NDArray[np.floating]:
        """The output layer's pre-activations (m, n_outputs) for inputs ``x`` (m, n_features),
        already of :attr:`dtype` and the model's full input width (a two-class logistic
        model has one output).  Used by the open-set novelty (:mod:`thor.library.calibration`)."""
        return self.hidden_and_logits(x)[1]

    def hidden_and_logits(self, x: NDArray[np.floating]) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
        """The last hidden layer's activations (m, width, after the ReLU) and :meth:`logits`
        of one forward pass (the Mahalanobis novelty, :mod:`thor.library.novelty`, reads the
        former)."""
        h = x if self.support is None else x[:, self.support]
        hidden = h
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w
            h += b
            if k < last:
                np.maximum(h, 0, out=h)
                hidden = h
        return hidden, h

    def proba_from_logits(self, h: NDArray[np.floating]) -> NDArray[np.floating]:
        """Class probabilities (m, n_model_classes) from :meth:`logits` (``h`` is overwritten)."""
        if self.logistic:
            p = 1.0 / (1.0 + np.exp(-h[:, 0]))
            return np.stack([1.0 - p, p], axis=1)
        h -= h.max(axis=1, keepdims=True)
        np.exp(h, out=h)
        h /= h.sum(axis=1, keepdims=True)
        return h

    def predict_proba(self, x: NDArray[np.floating]) -> NDArray[np.floating]:
        """Class probabilities (m, n_model_classes) for inputs ``x`` (m, n_features),
        already of :attr:`dtype` and the model's full input width."""
        return self.proba_from_logits(self.logits(x))


def compile_forward(model: Pipeline) -> MlpForward | None:
    """The forward pass of a ``[VarianceThreshold,] MLPClassifier`` pipeline with ReLU
    hidden layers and a softmax (or two-class logistic) output; ``None`` for any other."""
    steps = [step for _, step in model.steps]
    support = None
    if len(steps) == 2 and isinstance(steps[0], VarianceThreshold):
        support = np.flatnonzero(steps[0].get_support()).astype(np.intp)
        steps = steps[1:]
    if len(steps) != 1 or type(steps[0]) is not MLPClassifier:
        return None
    mlp = steps[0]
    if mlp.activation != "relu" or mlp.out_activation_ not in ("softmax", "logistic"):
        return None
    dtype = mlp.coefs_[0].dtype
    weights = tuple(np.ascontiguousarray(w, dtype=dtype) for w in mlp.coefs_)
    biases = tuple(np.ascontiguousarray(b, dtype=dtype) for b in mlp.intercepts_)
    return MlpForward(support=support, weights=weights, biases=biases, logistic=mlp.out_activation_ == "logistic")
