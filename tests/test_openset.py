"""Open-set recognition: the novelty score, ``max_novelty``, logits and energy of the models."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thor.errors import InvalidParameterError
from thor.library import Library, LibraryConfig, build_library
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
from thor.library.forward import compile_forward
from thor.normalize import NormalizedView
from thor.recognize import Recognizer, RecognizerParams, _novelty
from thor.synthetic.procedural import make_object
from thor.synthetic.views import GROUPS

CLASSES = ("cracker_box", "soup_can", "bottle")
CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=30.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=60, patience=8),
    heldout_fraction=0.0,
    n_jobs=1,
)


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Library:
    path = tmp_path_factory.mktemp("openlib") / "lib"
    build_library({n: make_object(n) for n in CLASSES}, path, CONFIG, progress=False)
    return Library.load(path)


def box_view(size: tuple[float, float, float] = (0.5, 0.2, 0.15), seed: int = 0) -> NormalizedView:
    """A camera-facing box surface (scaled units), unoccluded."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = size
    pts = np.column_stack([rng.random(3000) * ex, rng.random(3000) * ey, rng.random(3000) * 1e-3])
    pts[:, 2] += np.where(rng.random(3000) < 0.3, rng.random(3000) * ez, 0)
    return NormalizedView(
        points=pts,
        transform=np.eye(4),
        camera_position=np.array([ex / 2, ey / 2, -1.0]),
        camera_direction=np.array([0.0, 0.0, 1.0]),
        extents=pts.max(axis=0),
        boundary=np.zeros(3000, dtype=bool),
    )


probability_rows = st.integers(2, 8).flatmap(
    lambda c: st.lists(
        st.lists(st.floats(0, 1, allow_nan=False), min_size=c, max_size=c).filter(lambda r: sum(r) > 0),
        min_size=1,
        max_size=3,
    )
)


@settings(max_examples=60, deadline=None)
@given(rows=probability_rows, label=st.integers(0, 7))
def test_novelty_is_one_minus_the_mean_support_of_the_answer(rows: list[list[float]], label: int) -> None:
    probas = {g: np.asarray(r) / sum(r) for g, r in zip(GROUPS, rows, strict=False)}
    groups = list(probas)
    label %= len(rows[0])
    nov = _novelty(probas, groups, label)
    assert 0.0 <= nov <= 1.0
    assert nov == pytest.approx(1.0 - np.mean([probas[g][label] for g in groups]), abs=1e-12)
    # Full, unanimous support is novelty 0; no support at all is novelty 1.
    one_hot = {g: np.eye(len(rows[0]))[label] for g in groups}
    assert _novelty(one_hot, groups, label) == 0.0
    assert _novelty(one_hot, groups, (label + 1) % len(rows[0])) == 1.0


def test_predict_scores_agree_with_predict_proba(library: Library) -> None:
    rng = np.random.default_rng(1)
    for (g, n), model in library.models_.items():
        x = rng.random((4, n * library.params_.pi_size))
        proba, energy = library.predict_scores(g, n, x)
        np.testing.assert_allclose(proba, library.predict_proba(g, n, x), atol=1e-5)
        forward = compile_forward(model)
        assert forward is not None and energy is not None
        h = np.asarray(forward.logits(x.astype(forward.dtype)), dtype=np.float64)
        z = np.concatenate([np.zeros_like(h), h], axis=1) if forward.logistic else h
        np.testing.assert_allclose(energy, np.log(np.exp(z).sum(axis=1)), rtol=1e-6)
        # Temperature > 1 flattens the distribution, < 1 sharpens it; the ranking is kept.
        hot, _ = library.predict_scores(g, n, x, temperature=4.0)
        cold, _ = library.predict_scores(g, n, x, temperature=0.25)
        assert (hot.max(axis=1) <= proba.max(axis=1) + 1e-6).all()
        assert (cold.max(axis=1) >= proba.max(axis=1) - 1e-6).all()
        np.testing.assert_array_equal(hot.argmax(axis=1), proba.argmax(axis=1))


def test_predict_scores_rejects_non_finite_descriptors(library: Library) -> None:
    g, n = next(iter(library.models_))
    x = np.full((1, n * library.params_.pi_size), np.nan)
    with pytest.raises(InvalidParameterError, match="NaN"):
        library.predict_scores(g, n, x)


def test_results_carry_novelty_and_energy(library: Library) -> None:
    r = Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(box_view())
    assert r.status == "ok" and r.novelty is not None and r.energy is not None
    assert 0.0 <= r.novelty <= 1.0 and math.isfinite(r.energy)
    for heur in (True, False):
        r = Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(box_view(), use_heuristics=heur)
        assert r.novelty is not None
        # Groups unanimous on the answer: the novelty is one minus their mean confidence.
        if {lbl for lbl, _ in r.predictions.values()} == {r.label}:
            assert r.novelty == pytest.approx(1.0 - np.mean([p for _, p in r.predictions.values()]), abs=1e-6)
        else:  # a group that answered otherwise gives the answer less than its own best
            assert r.novelty > 1.0 - np.mean([p for _, p in r.predictions.values()])


def test_max_novelty_answers_unknown(library: Library) -> None:
    view = box_view((0.3, 0.3, 0.3))
    free = Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(view)
    assert free.novelty is not None and free.label is not None
    below = Recognizer(library, RecognizerParams(max_workers=1, max_novelty=free.novelty / 2)).recognize_view(view)
    if free.novelty > 0:
        assert below.status == "unknown" and below.label is None and below.top_k == free.top_k
        assert below.novelty == free.novelty
    kept = Recognizer(library, RecognizerParams(max_workers=1, max_novelty=1.0)).recognize_view(view)
    assert kept.status == "ok" and kept.label == free.label


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), float("inf"), "0.5", True])
def test_max_novelty_is_validated(bad: object) -> None:
    with pytest.raises(InvalidParameterError, match="max_novelty"):
        RecognizerParams(max_novelty=bad)  # type: ignore[arg-type]
