"""Open-set recognition: the novelty score, ``max_novelty``, logits and energy of the models;
calibration (temperature fit, ECE, reliability bins, the manifest's ``calibration``)."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _library import CLASSES, box_view
from thor.calibrate import CalibrationParams, calibrate_library
from thor.cli.entry import main
from thor.errors import CalibrationError, InvalidParameterError, LibraryFormatError
from thor.evaluation.openset import summarize_open_set
from thor.evaluation.records import InstanceRecord
from thor.groups import GROUPS
from thor.library import Library
from thor.library.calibration import (
    TEMPERATURE_RANGE,
    Calibration,
    expected_calibration_error,
    fit_temperature,
    reliability_bins,
)
from thor.library.format import FORMAT_KEYS, write_library
from thor.library.forward import compile_forward
from thor.recognize import Recognizer, RecognizerParams
from thor.recognize.decision import support_novelty
from thor.synthetic.procedural import make_object
from thor.synthetic.scenes import SceneParams, generate_scenes


@pytest.fixture(scope="module")
def library(small_library: Library) -> Library:
    return small_library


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
    nov = support_novelty(probas, groups, label)
    assert 0.0 <= nov <= 1.0
    assert nov == pytest.approx(1.0 - np.mean([probas[g][label] for g in groups]), abs=1e-12)
    # Full, unanimous support is novelty 0; no support at all is novelty 1.
    one_hot = {g: np.eye(len(rows[0]))[label] for g in groups}
    assert support_novelty(one_hot, groups, label) == 0.0
    assert support_novelty(one_hot, groups, (label + 1) % len(rows[0])) == 1.0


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


# ------------------------------------------------------------------------------ calibration


@pytest.mark.parametrize("t0", [0.3, 1.0, 3.0])
def test_fit_temperature_recovers_the_temperature_labels_were_drawn_at(t0: float) -> None:
    rng = np.random.default_rng(int(10 * t0))
    z = rng.normal(0, 3, size=(4000, 5))
    p = np.exp(z / t0)
    p /= p.sum(axis=1, keepdims=True)
    labels = [int(rng.choice(5, p=row)) for row in p]
    assert fit_temperature(list(z), labels) == pytest.approx(t0, rel=0.1)


def test_fit_temperature_takes_rows_of_different_lengths() -> None:
    rows = [np.array([3.0, 0.0]), np.array([0.0, 3.0, 0.0]), np.array([3.0, 0.0, 0.0, 0.0])]
    lo, hi = TEMPERATURE_RANGE
    right = fit_temperature(rows, [0, 1, 0])  # always right: sharpen (the NLL is flat near 0 below ~0.1)
    assert lo <= right < 0.2
    wrong = fit_temperature(rows, [1, 0, 3])  # confidently wrong: flatten towards uniform
    assert 5.0 < wrong <= hi


@pytest.mark.parametrize(
    ("logits", "labels"),
    [([], []), ([np.zeros(3)], []), ([np.zeros(3)], [3]), ([np.zeros(3)], [-1]), ([np.array([0.0, np.nan])], [0])],
)
def test_fit_temperature_rejects_bad_data(logits: list[np.ndarray], labels: list[int]) -> None:
    with pytest.raises(CalibrationError, match="fit_temperature"):
        fit_temperature(logits, labels)


@settings(max_examples=60, deadline=None)
@given(
    conf=st.lists(st.floats(0, 1, allow_nan=False), min_size=1, max_size=60),
    data=st.data(),
    n_bins=st.integers(1, 20),
)
def test_reliability_bins_partition_the_answers(conf: list[float], data: st.DataObject, n_bins: int) -> None:
    correct = data.draw(st.lists(st.booleans(), min_size=len(conf), max_size=len(conf)))
    b = reliability_bins(conf, correct, n_bins)
    assert b.count.sum() == len(conf) and b.edges.size == n_bins + 1
    used = b.count > 0
    assert (b.confidence[used] >= b.edges[:-1][used] - 1e-12).all()
    assert (b.confidence[used] <= b.edges[1:][used] + 1e-12).all()
    assert 0.0 <= b.ece <= 1.0
    assert expected_calibration_error(conf, correct, n_bins) == b.ece


def test_expected_calibration_error_of_known_cases() -> None:
    assert expected_calibration_error([0.8] * 10, [True] * 8 + [False] * 2) == pytest.approx(0.0)
    assert expected_calibration_error([1.0] * 4, [False] * 4) == pytest.approx(1.0)
    assert expected_calibration_error([0.9, 0.1], [True, False]) == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("conf", "correct", "n_bins"),
    [
        ([1.5], [True], 15),
        ([-0.1], [True], 15),
        ([float("nan")], [True], 15),
        ([0.5, 0.5], [True], 15),
        ([0.5], [True], 0),
    ],
)
def test_reliability_bins_reject_bad_input(conf: list[float], correct: list[bool], n_bins: int) -> None:
    with pytest.raises(InvalidParameterError):
        reliability_bins(conf, correct, n_bins)


calibrations = st.builds(
    Calibration,
    temperatures=st.dictionaries(st.sampled_from(GROUPS), st.floats(*TEMPERATURE_RANGE), min_size=1),
    n_instances=st.just({}),
    seeds=st.lists(st.integers(0, 2**31), min_size=1, max_size=3).map(tuple),
    n_scenes=st.integers(0, 100),
    ece_before=st.floats(0, 1),
    ece_after=st.floats(0, 1),
).map(lambda c: replace(c, n_instances={g: 7 for g in c.temperatures}))


@settings(max_examples=50, deadline=None)
@given(cal=calibrations)
def test_calibration_round_trips_through_json(cal: Calibration) -> None:
    doc = json.loads(json.dumps(cal.to_dict()))
    assert Calibration.from_dict(doc) == cal


GOOD = Calibration({"front": 1.5}, {"front": 3}, (9000,), 2, 0.2, 0.05).to_dict()


@pytest.mark.parametrize(
    "change",
    [
        {"version": 2},
        {"version": True},
        {"temperatures": {"back": 1.0}},
        {"temperatures": {"front": 0.0}},
        {"temperatures": {"front": "1"}},
        {"temperatures": []},
        {"n_instances": {}},
        {"n_instances": {"front": -1}},
        {"seeds": []},
        {"seeds": [1.5]},
        {"n_scenes": -1},
        {"ece_before": 1.5},
        {"ece_after": float("nan")},
        {"extra": 1},
    ],
)
def test_calibration_from_dict_is_strict(change: dict[str, object]) -> None:
    with pytest.raises(LibraryFormatError, match="calibration"):
        Calibration.from_dict({**GOOD, **change}, "library x")
    with pytest.raises(LibraryFormatError, match="calibration"):
        Calibration.from_dict({k: v for k, v in GOOD.items() if k != "version"})


@pytest.mark.parametrize(
    "kwargs",
    [{"seeds": ()}, {"seeds": [1]}, {"seeds": (-1,)}, {"n_scenes": 0}, {"per_group": "yes"}, {"use_heuristics": 1}],
)
def test_calibration_params_are_validated(kwargs: dict[str, object]) -> None:
    with pytest.raises(InvalidParameterError):
        CalibrationParams(**kwargs)  # type: ignore[arg-type]


def test_calibrate_library_stores_temperatures_that_recognition_applies(library: Library, tmp_path: Path) -> None:
    assert library.calibration_ is None  # a library built without calibration loads as before
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    params = CalibrationParams(seeds=(9000,), n_scenes=2, scenes=SceneParams(n_objects=(2, 3)))
    cal = calibrate_library(path, {n: make_object(n) for n in CLASSES}, params)
    lib = Library.load(path)  # checksums verify: the manifest was rewritten with its sidecar
    assert lib.calibration_ == cal and set(cal.temperatures) <= set(GROUPS) and cal.temperatures
    assert sum(cal.n_instances.values()) > 0 and cal.seeds == (9000,)
    assert len(set(cal.temperatures.values())) == 1  # the default: one temperature shared by the groups
    view = box_view()
    on = Recognizer(lib, RecognizerParams(max_workers=1, use_heuristics=False)).recognize_view(view)
    off = Recognizer(lib, RecognizerParams(max_workers=1, use_heuristics=False, calibrated=False)).recognize_view(view)
    base = Recognizer(library, RecognizerParams(max_workers=1, use_heuristics=False)).recognize_view(view)
    assert off.probability == base.probability and off.predictions == base.predictions
    for g, (label, p) in on.predictions.items():  # same ranking per group, another confidence
        assert label == off.predictions[g][0]
        t = cal.temperatures.get(g, 1.0)
        q = off.predictions[g][1]
        assert p == pytest.approx(q, abs=1e-6) if abs(t - 1) < 1e-6 or q > 1 - 1e-6 else p != q


def test_a_tampered_calibration_is_refused(library: Library, tmp_path: Path) -> None:
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    manifest = {k: v for k, v in library.manifest.items() if k not in FORMAT_KEYS}
    manifest["calibration"] = {**GOOD, "temperatures": {"front": -1.0}}
    write_library(path, manifest, library.models_, overwrite=True)  # consistent checksums, bad field
    with pytest.raises(LibraryFormatError, match="temperatures"):
        Library.load(path)


def test_calibrate_library_needs_instances_of_the_library_classes(library: Library, tmp_path: Path) -> None:
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    others = {n: make_object(n) for n in ("mug", "bowl")}
    params = CalibrationParams(seeds=(9000,), n_scenes=1, scenes=SceneParams(n_objects=(2, 2)))
    with pytest.raises(CalibrationError, match="no instance"):
        calibrate_library(path, others, params)
    assert Library.load(path).calibration_ is None  # nothing written


# ------------------------------------------------------------------------------ open-set evaluation


def _record(truth: str, status: str, predicted: str | None = None) -> InstanceRecord:
    return InstanceRecord(frame_id="f", instance_id=1, truth=truth, predicted=predicted, status=status)


def test_summarize_open_set_counts_and_confusion() -> None:
    records = [
        _record("a", "ok", "a"),
        _record("a", "ok", "b"),
        _record("b", "unknown"),
        _record("b", "failed"),
        _record("z", "unknown"),
        _record("z", "ok", "a"),
        _record("y", "unknown"),
    ]
    s = summarize_open_set(records, ["a", "b"])
    assert (s.known.n, s.known.accepted, s.known.rejected, s.known.failed, s.known.correct) == (4, 2, 1, 1, 1)
    assert (s.unknown.n, s.unknown.accepted, s.unknown.rejected, s.unknown.correct) == (3, 1, 2, 0)
    assert s.accuracy_accepted_known == 0.5 and s.known_accepted == 0.5
    assert s.unknown_rejected == pytest.approx(2 / 3) and s.open_set_accuracy == pytest.approx(3 / 7)
    assert s.unknown_classes == ["y", "z"]
    assert s.confusion.rows == ["a", "b", "unknown"] and s.confusion.columns == ["a", "b", "unknown", "failed"]
    assert s.confusion.counts == [[1, 1, 0, 0], [0, 0, 1, 1], [1, 0, 2, 0]]
    assert sum(map(sum, s.confusion.counts)) == len(records)
    assert json.loads(json.dumps(s.to_dict()))["known"]["n"] == 4


def test_summarize_open_set_rejects_bad_input() -> None:
    with pytest.raises(InvalidParameterError):
        summarize_open_set([], ["a"])
    with pytest.raises(InvalidParameterError, match="classes"):
        summarize_open_set([_record("a", "ok", "a")], [])
    with pytest.raises(InvalidParameterError, match="not library classes"):
        summarize_open_set([_record("a", "ok", "q")], ["a", "b"])


def test_evaluate_open_set_command(library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenes = tmp_path / "scenes"
    meshes = {n: make_object(n) for n in (*CLASSES, "mug")}  # the mug is not in the library
    generate_scenes(meshes, scenes, n=1, seed=7000, params=SceneParams(n_objects=(4, 4)))
    out = tmp_path / "report"
    argv = ["evaluate", str(library.path), str(scenes), "-o", str(out), "--workers", "1", "--open-set"]
    assert main([*argv, "--max-novelty", "0.5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)["open_set"]
    assert doc["unknown_classes"] == ["mug"] and doc["unknown"]["n"] == 2  # both cameras see it
    assert doc["known"]["n"] == 6 and doc["confusion"]["rows"][-1] == "unknown"
    assert json.loads((out / "openset.json").read_text()) == doc
    # Without --open-set the mug's ground truth is an error of the dataset (not a library class).
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(library.path), str(scenes), "-o", str(tmp_path / "r2"), "--workers", "1"])
    assert exc.value.code == 1
    assert "mug" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra",
    [
        ["--max-novelty", "0.5"],
        ["--reject-below", "0.5"],
        ["--open-set", "--max-novelty", "1.5"],
        ["--open-set", "--segment"],
    ],
)
def test_evaluate_open_set_usage_errors(tmp_path: Path, extra: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(tmp_path), str(tmp_path), "-o", str(tmp_path / "r"), *extra])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip()


def test_calibrate_library_per_group_fits_each_group_on_its_own_instances(library: Library, tmp_path: Path) -> None:
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    scenes = SceneParams(n_objects=(2, 3))
    shared = calibrate_library(path, None, CalibrationParams(seeds=(9000,), n_scenes=2, scenes=scenes))
    own = calibrate_library(path, None, CalibrationParams(seeds=(9000,), n_scenes=2, scenes=scenes, per_group=True))
    assert own.n_instances == shared.n_instances and set(own.temperatures) == set(shared.temperatures)
    assert Library.load(path).calibration_ == own  # the last calibration replaces the first
    t = next(iter(shared.temperatures.values()))
    # The shared temperature lies within the per-group ones (the pooled NLL is their sum).
    assert min(own.temperatures.values()) - 1e-3 <= t <= max(own.temperatures.values()) + 1e-3
