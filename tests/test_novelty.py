"""The Mahalanobis novelty (thor.library.novelty), its storage in the library (format's
array files), the calibration's version-2 operating point (references, thresholds), the
recognizer's combined novelty and ``max_novelty="calibrated"``, ``thor calibrate`` and the
reliability diagram of the evaluation report."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from sklearn.covariance import ledoit_wolf
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline

from _library import CLASSES, box_view
from thor.calibrate import CalibrationParams, calibrate_library_report
from thor.cli.entry import main
from thor.errors import (
    CalibrationError,
    InvalidParameterError,
    LibraryFormatError,
    LibraryIntegrityError,
    NotCalibratedError,
)
from thor.evaluation.records import InstanceRecord
from thor.evaluation.report import calibration_summary
from thor.figures.reliability import reliability_figure, save_reliability_figure
from thor.library import Library
from thor.library.calibration import MAX_REFERENCE, Calibration, reliability_bins
from thor.library.format import FORMAT_KEYS, load_arrays, verify_library, write_library
from thor.library.forward import compile_forward
from thor.library.novelty import NOVELTY_METHOD, fit_model_stats, pack_stats, stats_file_name, unpack_stats
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.procedural import make_object
from thor.synthetic.scenes import SceneParams, generate_scenes

SCENES = SceneParams(n_objects=(2, 3))


@pytest.fixture(scope="module")
def library(small_library: Library) -> Library:
    return small_library


@pytest.fixture(scope="module")
def calibrated(small_library: Library, tmp_path_factory: pytest.TempPathFactory) -> tuple[Library, Any]:
    """A calibrated copy of the session library and its calibration report (read-only)."""
    path = tmp_path_factory.mktemp("calibrated") / "lib"
    shutil.copytree(small_library.path, path)
    meshes = {n: make_object(n) for n in CLASSES}
    report = calibrate_library_report(path, meshes, CalibrationParams(seeds=(9000,), n_scenes=2, scenes=SCENES))
    return Library.load(path), report


def _manifest(lib: Library) -> dict[str, Any]:
    return {k: v for k, v in lib.manifest.items() if k not in FORMAT_KEYS}


# ------------------------------------------------------------------------------ the statistics


def _tiny_mlp(seed: int, n_classes: int = 3) -> tuple[Pipeline, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(n_classes), 30)
    x = (rng.normal(size=(y.size, 8)) + y[:, None]).astype(np.float32)
    mlp = MLPClassifier(hidden_layer_sizes=(6,), max_iter=300, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # a tiny fit's convergence is not under test
        model = Pipeline([("mlp", mlp)]).fit(x, y)
    return model, x, y


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
@example(seed=857)  # even count, middle pair 0.78 / 1.40: np.median of the distances is -0.043
def test_distance_is_the_tied_mahalanobis_distance_to_the_closest_class(seed: int) -> None:
    model, x, y = _tiny_mlp(seed)
    stats = fit_model_stats(model, x, y)
    assert stats is not None and stats.dim == 6 and stats.n_train == y.size
    forward = compile_forward(model)
    assert forward is not None
    hidden = forward.hidden_and_logits(x)[0].astype(np.float64)
    means = np.stack([hidden[y == c].mean(axis=0) for c in range(3)])
    cov, _ = ledoit_wolf(hidden - means[y], assume_centered=True)
    lam, vec = np.linalg.eigh(cov)
    lam = np.maximum(lam, 1e-12 * max(np.trace(cov) / 6, 1.0))
    precision = (vec / lam) @ vec.T
    probe = hidden[:5] + np.random.default_rng(seed).normal(size=(5, 6))
    want = np.array([min((p - m) @ precision @ (p - m) for m in means) for p in probe])
    assert stats.squared(probe) == pytest.approx(want, rel=2e-3, abs=1e-3)
    # log scale relative to the median training view: the scale is the median squared distance,
    # so 0 lies between the two middle training distances.  (Not np.median of the logs: with an
    # even count that is the log of the middle pair's geometric mean over their arithmetic
    # mean, e.g. -0.043 for seed 857, whose middle pair is 0.78 and 1.40.)
    assert stats.scale == pytest.approx(float(np.median(stats.squared(hidden))), rel=1e-12)
    ranked = np.sort(stats.distance(hidden))
    assert ranked[(ranked.size - 1) // 2] <= 0.0 <= ranked[ranked.size // 2]
    # far from every class is farther
    assert stats.distance(hidden[:1] + 1e3)[0] > stats.distance(hidden[:1])[0]


def test_hidden_and_logits_is_one_forward_pass_of_the_mlp() -> None:
    model, x, _ = _tiny_mlp(1)
    forward = compile_forward(model)
    assert forward is not None
    hidden, logits = forward.hidden_and_logits(x)
    mlp = model[-1]
    want_hidden = np.maximum(x @ mlp.coefs_[0] + mlp.intercepts_[0], 0)
    assert hidden == pytest.approx(want_hidden, rel=1e-5, abs=1e-5)
    assert logits == pytest.approx(forward.logits(x), rel=1e-6)


def test_fit_model_stats_rejects_bad_input_and_skips_models_without_a_forward_pass() -> None:
    model, x, y = _tiny_mlp(2)
    with pytest.raises(InvalidParameterError, match="training matrix"):
        fit_model_stats(model, x[:5], y)
    with pytest.raises(InvalidParameterError, match="labels among"):
        fit_model_stats(model, x, y + 7)
    with pytest.raises(InvalidParameterError):
        fit_model_stats(model, x[:0], y[:0])
    from sklearn.preprocessing import StandardScaler

    other = Pipeline([("s", StandardScaler()), ("m", model[-1])])  # not a compiled shape
    assert fit_model_stats(other, x, y) is None


# ------------------------------------------------------------------------------ storage


def test_a_built_library_stores_checksummed_statistics_for_every_model(library: Library) -> None:
    doc = library.manifest["novelty"]
    assert doc["version"] == 1 and doc["method"] == NOVELTY_METHOD
    assert set(library.novelty_) == set(library.models_)
    files = library.manifest["files"]
    for key, stats in library.novelty_.items():
        rel = stats_file_name(key)
        assert rel in files and doc["models"][f"{key[0]}/{key[1]}"]["file"] == rel
        assert stats.means.dtype == np.float32 and stats.whitening.shape == (stats.dim, stats.dim)
        assert stats.classes.tolist() == library.models_[key].classes_.tolist()
    view = box_view()
    r = Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(view)
    assert r.distance is not None and np.isfinite(r.distance)
    assert r.novelty_kind == "support"  # not calibrated: no reference to rank against


def test_a_changed_statistics_file_is_refused(library: Library, tmp_path: Path) -> None:
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    target = path / stats_file_name(("front", 1))
    data = bytearray(target.read_bytes())
    data[-30] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(LibraryIntegrityError, match="sha256"):
        Library.load(path)


def test_a_library_without_statistics_loads_and_falls_back_to_the_support_novelty(
    library: Library, tmp_path: Path
) -> None:
    path = tmp_path / "lib"
    manifest = _manifest(library)
    del manifest["novelty"]
    write_library(path, manifest, library.models_)  # as a library of an older thor
    old = Library.load(path)
    assert old.novelty_ == {} and old.arrays_ == {}
    r = Recognizer(old, RecognizerParams(max_workers=1)).recognize_view(box_view())
    assert r.distance is None and r.novelty_kind == "support"
    same = Recognizer(library, RecognizerParams(max_workers=1)).recognize_view(box_view())
    assert r.novelty == same.novelty and r.label == same.label
    with pytest.raises(NotCalibratedError, match="without Mahalanobis statistics"):
        Recognizer(old, RecognizerParams(novelty="combined"))


def _entry(lib: Library) -> dict[str, Any]:
    return dict(lib.manifest["novelty"]["models"]["front/1"])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d, e: d.update(version=2), "version"),
        (lambda d, e: d.update(version=True), "version"),
        (lambda d, e: d.update(method="knn"), "method"),
        (lambda d, e: d.update(extra=1), "exactly the keys"),
        (lambda d, e: d.update(models={}), "non-empty"),
        (lambda d, e: d["models"].update({"front/99": e}), "not a model"),
        (lambda d, e: d["models"].update({"front/1": {**e, "dim": 3}}), "dim"),
        (lambda d, e: d["models"].update({"front/1": {**e, "dim": True}}), "dim"),
        (lambda d, e: d["models"].update({"front/1": {**e, "scale": -1.0}}), "scale"),
        (lambda d, e: d["models"].update({"front/1": {**e, "scale": "1"}}), "scale"),
        (lambda d, e: d["models"].update({"front/1": {**e, "n_train": 0}}), "n_train"),
        (lambda d, e: d["models"].update({"front/1": {**e, "classes": [0, 1]}}), "classes"),
        (lambda d, e: d["models"].update({"front/1": {**e, "file": "novelty/side_01.npz"}}), "file"),
        (lambda d, e: d["models"].update({"front/1": {k: v for k, v in e.items() if k != "scale"}}), "keys"),
    ],
)
def test_a_bad_novelty_manifest_entry_is_refused(library: Library, tmp_path: Path, change: Any, match: str) -> None:
    path = tmp_path / "lib"
    manifest = _manifest(library)
    doc = json.loads(json.dumps(manifest["novelty"]))
    change(doc, _entry(library))
    manifest["novelty"] = doc
    write_library(path, manifest, library.models_, arrays=library.arrays_)  # consistent checksums
    with pytest.raises(LibraryFormatError, match=match):
        Library.load(path)


@pytest.mark.parametrize(
    ("arrays", "match"),
    [
        ({"means": np.zeros((2, 2), dtype=np.float32)}, "exactly the arrays"),
        ({"means": np.zeros((3, 64)), "whitening": np.zeros((64, 64), dtype=np.float32)}, "float32"),
        (
            {"means": np.zeros((3, 64), dtype=np.float32), "whitening": np.zeros((63, 64), dtype=np.float32)},
            "float32",
        ),
        (
            {"means": np.full((3, 64), np.nan, dtype=np.float32), "whitening": np.zeros((64, 64), dtype=np.float32)},
            "finite",
        ),
    ],
)
def test_bad_statistics_arrays_are_refused(
    library: Library, tmp_path: Path, arrays: dict[str, np.ndarray], match: str
) -> None:
    path = tmp_path / "lib"
    files = {**library.arrays_, stats_file_name(("front", 1)): arrays}
    write_library(path, _manifest(library), library.models_, arrays=files)
    with pytest.raises(LibraryFormatError, match=match):
        Library.load(path)


@pytest.mark.parametrize(
    ("rel", "named", "match"),
    [
        ("../x.npz", {"a": np.zeros(2)}, "plain relative path"),
        ("models/x.npz", {"a": np.zeros(2)}, "outside models"),
        ("novelty/x.txt", {"a": np.zeros(2)}, "npz"),
        ("x.npz", {"a": np.zeros(2)}, "<folder>"),
        ("novelty/x.npz", {}, "map array names"),
        ("novelty/x.npz", {"not a name": np.zeros(2)}, "identifier"),
        ("novelty/x.npz", {"a": np.array(["s"], dtype=object)}, "numeric"),
        ("novelty/x.npz", {"a": [1.0, 2.0]}, "numeric"),
    ],
)
def test_write_library_checks_its_array_files(
    library: Library, tmp_path: Path, rel: str, named: dict[str, Any], match: str
) -> None:
    with pytest.raises((LibraryFormatError, LibraryIntegrityError), match=match):
        write_library(tmp_path / "lib", _manifest(library), library.models_, arrays={rel: named})
    assert not (tmp_path / "lib").exists()


def test_array_files_round_trip_and_are_verified(library: Library, tmp_path: Path) -> None:
    path = tmp_path / "lib"
    extra = {"extra/a.npz": {"x": np.arange(5, dtype=np.int16), "y": np.eye(2)}}
    write_library(path, _manifest(library), library.models_, arrays={**library.arrays_, **extra})
    manifest = verify_library(path)
    got = load_arrays(path, manifest)
    assert got["extra/a.npz"]["x"].tolist() == list(range(5)) and got["extra/a.npz"]["y"].dtype == np.float64
    (path / "extra" / "a.npz").write_bytes(b"not a zip")
    with pytest.raises(LibraryIntegrityError):
        load_arrays(path, manifest)


def test_array_files_are_the_same_bytes_whenever_written(library: Library, tmp_path: Path) -> None:
    import time

    write_library(tmp_path / "a", _manifest(library), library.models_, arrays=library.arrays_)
    time.sleep(2.1)  # zip timestamps have a 2 s resolution
    write_library(tmp_path / "b", _manifest(library), library.models_, arrays=library.arrays_)
    for rel in library.arrays_:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()


def test_pack_and_unpack_round_trip(library: Library) -> None:
    doc, arrays = pack_stats(library.novelty_)
    assert doc is not None
    back = unpack_stats(doc, arrays, library.models_, "test")
    for key, s in library.novelty_.items():
        assert np.array_equal(back[key].means, s.means) and back[key].scale == s.scale
    assert pack_stats({("front", 1): None}) == (None, {})


# ------------------------------------------------------------------------------ calibration v2

refs = st.lists(st.floats(0, 1), min_size=1, max_size=20).map(lambda v: tuple(sorted(v)))
dists = st.lists(st.floats(-50, 50), min_size=1, max_size=20).map(lambda v: tuple(sorted(v)))


@st.composite
def calibrations_v2(draw: st.DrawFn) -> Calibration:
    with_distance = draw(st.booleans())
    reference = {"support": draw(refs), **({"distance": draw(dists)} if with_distance else {})}
    kinds = ["support", "combined"] if with_distance else ["support"]
    return Calibration(
        temperatures={"front": draw(st.floats(0.05, 20))},
        n_instances={"front": draw(st.integers(0, 100))},
        seeds=(draw(st.integers(0, 2**31)),),
        n_scenes=draw(st.integers(0, 10)),
        ece_before=draw(st.floats(0, 1)),
        ece_after=draw(st.floats(0, 1)),
        coverage=draw(st.floats(0.01, 1)),
        thresholds={k: draw(st.floats(0, 1)) for k in kinds},
        reference=reference,
    )


@settings(max_examples=50, deadline=None)
@given(cal=calibrations_v2())
def test_version_2_calibration_round_trips_through_json(cal: Calibration) -> None:
    doc = json.loads(json.dumps(cal.to_dict()))
    assert doc["version"] == 2
    assert Calibration.from_dict(doc) == cal


def test_a_version_1_calibration_still_parses_and_has_no_thresholds() -> None:
    v1 = {
        "version": 1,
        "temperatures": {"front": 1.5},
        "n_instances": {"front": 3},
        "seeds": [9000],
        "n_scenes": 2,
        "ece_before": 0.2,
        "ece_after": 0.05,
    }
    cal = Calibration.from_dict(v1)
    assert cal.version == 1 and cal.thresholds == {} and cal.coverage is None
    assert cal.to_dict() == v1
    with pytest.raises(CalibrationError, match="no Mahalanobis distance reference"):
        cal.combined(0.1, 0.0)


GOOD2 = Calibration(
    {"front": 1.5},
    {"front": 3},
    (9000,),
    2,
    0.2,
    0.05,
    coverage=0.95,
    thresholds={"support": 0.4, "combined": 0.7},
    reference={"support": (0.1, 0.2), "distance": (-1.0, 2.0)},
).to_dict()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"version": 3}, "version"),
        ({"coverage": 0.0}, "coverage"),
        ({"coverage": None}, "coverage"),
        ({"thresholds": {"support": 0.4}}, "thresholds"),
        ({"thresholds": {"support": 1.4, "combined": 0.7}}, "thresholds"),
        ({"reference": {"distance": [1.0]}}, "reference"),
        ({"reference": {"support": [0.3, 0.1], "distance": [1.0]}}, "reference"),
        ({"reference": {"support": [1.5], "distance": [1.0]}}, "reference"),
        ({"reference": {"support": [], "distance": [1.0]}}, "reference"),
        ({"reference": {"support": [0.1] * (MAX_REFERENCE + 1), "distance": [1.0]}}, "reference"),
        ({"reference": {"support": [0.1], "energy": [1.0]}}, "reference"),
        ({"reference": {"support": [0.1]}}, "thresholds"),  # no distance: no combined threshold either
    ],
)
def test_bad_version_2_calibrations_are_refused(change: dict[str, Any], match: str) -> None:
    with pytest.raises(LibraryFormatError, match=match):
        Calibration.from_dict({**GOOD2, **change}, "library x")
    with pytest.raises(LibraryFormatError, match="keys"):
        Calibration.from_dict({k: v for k, v in GOOD2.items() if k != "thresholds"})


def test_inconsistent_calibrations_cannot_be_made() -> None:
    base: dict[str, Any] = dict(
        temperatures={"front": 1.0}, n_instances={"front": 1}, seeds=(1,), n_scenes=1, ece_before=0, ece_after=0
    )
    with pytest.raises(CalibrationError):
        Calibration(**base, coverage=0.9, reference={"support": (0.1,)}, thresholds={})
    with pytest.raises(CalibrationError):
        Calibration(**base, thresholds={"support": 0.5})


@settings(max_examples=60, deadline=None)
@given(
    support=refs,
    distance=dists,
    a=st.floats(0, 1),
    b=st.floats(-60, 60),
    da=st.floats(0, 1),
    db=st.floats(0, 60),
)
def test_combined_novelty_is_in_0_1_and_monotone_in_both_scores(
    support: tuple[float, ...], distance: tuple[float, ...], a: float, b: float, da: float, db: float
) -> None:
    cal = Calibration.from_dict({**GOOD2, "reference": {"support": list(support), "distance": list(distance)}}, "test")
    c = cal.combined(a, b)
    assert 0.0 <= c <= 1.0
    assert cal.combined(min(1.0, a + da), b) >= c and cal.combined(a, b + db) >= c
    assert cal.combined(2.0, 1e9) == 1.0 and cal.combined(-1.0, -1e9) == 0.0


def test_calibration_stores_thresholds_that_keep_the_coverage_of_known_instances(
    calibrated: tuple[Library, Any],
) -> None:
    lib, report = calibrated
    cal = lib.calibration_
    assert cal is not None and cal.version == 2 and cal == report.calibration
    assert cal.coverage == 0.95 and set(cal.thresholds) == {"support", "combined"}
    n = len(cal.reference["support"])
    assert n == len(cal.reference["distance"]) == int(report.after.count.sum())
    # in sample, the stored thresholds accept at least the coverage of the known instances
    support = np.asarray(cal.reference["support"])
    assert np.mean(support <= cal.thresholds["support"]) >= 0.95
    assert set(lib.novelty_) == set(lib.models_)  # the statistics survived the rewrite
    assert report.before.ece == pytest.approx(cal.ece_before) and report.after.ece == pytest.approx(cal.ece_after)


def test_the_recognizer_uses_the_combined_novelty_and_the_stored_threshold(calibrated: tuple[Library, Any]) -> None:
    lib, _ = calibrated
    cal = lib.calibration_
    assert cal is not None
    rec = Recognizer(lib, RecognizerParams(max_workers=1, max_novelty="calibrated"))
    assert rec.novelty_kind_ == "combined" and rec.max_novelty_ == cal.thresholds["combined"]
    r = rec.recognize_view(box_view())
    assert r.novelty_kind == "combined" and r.distance is not None and r.novelty is not None
    sup = Recognizer(lib, RecognizerParams(max_workers=1, novelty="support")).recognize_view(box_view())
    assert r.novelty == pytest.approx(cal.combined(sup.novelty or 0.0, r.distance))
    assert r.status == ("unknown" if r.novelty > cal.thresholds["combined"] else "ok")
    t = next(iter(cal.temperatures.values()))
    assert (r.uncalibrated is None) == (abs(t - 1.0) < 1e-12)
    support = Recognizer(lib, RecognizerParams(max_novelty="calibrated", novelty="support"))
    assert support.max_novelty_ == cal.thresholds["support"]
    with pytest.raises(InvalidParameterError, match="calibrated = False"):
        RecognizerParams(max_novelty="calibrated", calibrated=False)
    plain = Recognizer(lib, RecognizerParams(calibrated=False))  # no temperatures, no reference
    assert plain.novelty_kind_ == "support"


def test_calibrated_thresholds_of_an_uncalibrated_library_are_a_typed_error(library: Library, tmp_path: Path) -> None:
    with pytest.raises(NotCalibratedError, match=r"never calibrated.*thor calibrate") as exc:
        Recognizer(library, RecognizerParams(max_novelty="calibrated"))
    assert str(library.path) in str(exc.value)
    with pytest.raises(NotCalibratedError, match="thor calibrate"):
        Recognizer(library, RecognizerParams(novelty="combined"))
    path = tmp_path / "lib"  # a library calibrated by the previous thor (version 1)
    manifest = _manifest(library)
    manifest["calibration"] = {k: v for k, v in GOOD2.items() if k not in ("coverage", "thresholds", "reference")}
    manifest["calibration"]["version"] = 1
    write_library(path, manifest, library.models_, arrays=library.arrays_)
    old = Library.load(path)
    with pytest.raises(NotCalibratedError, match="version-1 calibration"):
        Recognizer(old, RecognizerParams(max_novelty="calibrated"))
    assert Recognizer(old, RecognizerParams()).novelty_kind_ == "support"


@pytest.mark.parametrize(
    "kwargs",
    [{"max_novelty": "auto"}, {"max_novelty": 1.5}, {"novelty": "energy"}, {"novelty": None}],
)
def test_open_set_params_are_validated(kwargs: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameterError):
        RecognizerParams(**kwargs)


@pytest.mark.parametrize("coverage", [0.0, 1.5, -0.1, float("nan"), "0.9"])
def test_calibration_coverage_is_validated(coverage: Any) -> None:
    with pytest.raises(InvalidParameterError):
        CalibrationParams(coverage=coverage)


# ------------------------------------------------------------------------------ reports and figures


def _rec(truth: str, predicted: str | None, p: float | None, raw: tuple[str, float] | None = None) -> InstanceRecord:
    status = "ok" if predicted is not None else "unknown"
    return InstanceRecord(
        frame_id="f", instance_id=1, truth=truth, predicted=predicted, status=status, probability=p, uncalibrated=raw
    )


def test_calibration_summary_before_and_after() -> None:
    records = [
        _rec("a", "a", 0.9, ("a", 0.99)),
        _rec("a", "b", 0.6, ("a", 0.7)),
        _rec("b", "b", 0.8),
        _rec("b", None, 0.2),
    ]
    doc, panels = calibration_summary(records)
    assert doc["n_answers"] == 3 and list(panels) == ["uncalibrated", "temperature-scaled"]
    after = reliability_bins([0.9, 0.6, 0.8], [True, False, True])
    before = reliability_bins([0.99, 0.7, 0.8], [True, True, True])
    assert doc["ece"] == pytest.approx(after.ece) and doc["ece_uncalibrated"] == pytest.approx(before.ece)
    doc, panels = calibration_summary([_rec("a", "a", 0.9)])
    assert doc["ece_uncalibrated"] is None and list(panels) == ["answers"]
    doc, panels = calibration_summary([_rec("a", None, 0.2)])
    assert doc["ece"] is None and panels == {}


@pytest.mark.parametrize("raw", [("a",), ("", 0.5), ("a", 1.5), ("a", "0.5"), ["a", 0.5]])
def test_instance_record_uncalibrated_is_validated(raw: Any) -> None:
    with pytest.raises(InvalidParameterError, match="uncalibrated"):
        _rec("a", "a", 0.5, raw)


def test_reliability_figure(tmp_path: Path) -> None:
    b = reliability_bins([0.1, 0.5, 0.9, 0.95], [False, True, True, True])
    out = save_reliability_figure({"before": b, "after": b}, tmp_path / "r.png", title="t")
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(InvalidParameterError):
        reliability_figure({})


@pytest.mark.parametrize("n_panels", [1, 2])
def test_reliability_figure_keeps_a_long_title_and_every_label_inside(n_panels: int) -> None:
    from matplotlib.text import Text

    b = reliability_bins([0.1, 0.5, 0.9, 0.95], [False, True, True, True])
    panels = {"uncalibrated": b, "temperature-scaled": b}
    title = "THOR evaluation of /home/someone/datasets/UW-IS-Occluded with /home/someone/libraries/lib-ycb-17"
    fig = reliability_figure(dict(list(panels.items())[:n_panels]), title=f"{title}: reliability of the answers")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text()]
    assert any("lib-ycb-17" in t.get_text() for t in texts)
    for t in texts:
        box = t.get_window_extent(renderer)
        assert box.x0 >= -2 and box.x1 <= width + 2 and box.y0 >= -2 and box.y1 <= height + 2, t.get_text()


# ------------------------------------------------------------------------------ the command line


def test_calibrate_command(library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    figure = tmp_path / "rel.png"
    argv = ["calibrate", str(path), "--scenes", "2", "--seed", "9000", "--figure", str(figure)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "ECE (15 bins):" in out and "before ->" in out and "thresholds keeping 95 %" in out and "combined" in out
    assert figure.read_bytes()[:4] == b"\x89PNG"
    cal = Library.load(path).calibration_
    assert cal is not None and cal.seeds == (9000,) and cal.n_scenes == 2
    assert main([*argv, "--per-group", "--coverage", "0.9", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["version"] == 2 and doc["coverage"] == 0.9 and "reference" not in doc
    assert doc["reliability_png"] == str(figure)
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"Mahalanobis statistics for {len(library.models_)} of {len(library.models_)} models" in text
    assert "calibration v2: 2 scenes x seeds [9000]" in text and "novelty thresholds combined" in text
    assert main(["inspect", str(library.path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["open_set"]["calibration"] is None
    # the default figure goes beside the library, never into it (its files are all listed)
    assert main(["calibrate", str(path), "--scenes", "1", "--seed", "9001"]) == 0
    assert (tmp_path / "lib-reliability.png").is_file()
    verify_library(path)


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], code: int = 1) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == code
    err = capsys.readouterr().err
    line = err.splitlines()[-1]  # a usage error (2) prints the usage first, a failure (1) only this line
    assert line.startswith(f"thor {argv[0]}: error:") and (code == 2 or err.count("\n") == 1), err
    return err


def test_calibrate_command_bad_input(library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "no such folder" in _fails(["calibrate", str(tmp_path / "nothing")], capsys)
    path = tmp_path / "lib"
    shutil.copytree(library.path, path)
    assert "no such file" in _fails(["calibrate", str(path), "--meshes", str(tmp_path / "none")], capsys)
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    make_object("mug").export(meshes / "mug.ply")
    make_object("bottle").export(meshes / "bottle.ply")
    assert "1 of the library's 3 classes" in _fails(["calibrate", str(path), "--meshes", str(meshes)], capsys)
    blocked = tmp_path / "file"
    blocked.write_text("x")
    assert "reliability diagram" in _fails(["calibrate", str(path), "--figure", str(blocked / "r.png")], capsys)
    for bad in (["--scenes", "0"], ["--coverage", "1.5"], ["--figure", "r.txt"], ["--seed", "-1"]):
        _fails(["calibrate", str(path), *bad], capsys, code=2)
    assert Library.load(path).calibration_ is None  # nothing was written by a failed command
    # a library of classes that are not embedded objects needs their meshes
    foreign = tmp_path / "foreign"
    manifest = _manifest(library)
    rename = {"bottle": "ycb_bottle"}
    manifest["classes"] = [rename.get(c, c) for c in manifest["classes"]]
    for key in ("rule_codes", "view_extents_mm", "n_samples", "skipped_views"):
        manifest[key] = {rename.get(c, c): v for c, v in manifest[key].items()}
    for m in manifest["metrics"].values():
        m["classes_trained"] = [rename.get(c, c) for c in m["classes_trained"]]
    write_library(foreign, manifest, library.models_, arrays=library.arrays_)
    assert "--meshes" in _fails(["calibrate", str(foreign)], capsys)


def test_recognize_and_evaluate_with_calibrated_thresholds(
    calibrated: tuple[Library, Any], library: Library, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lib, _ = calibrated
    scenes = tmp_path / "scenes"
    meshes = {n: make_object(n) for n in (*CLASSES, "mug")}
    generate_scenes(meshes, scenes, n=1, seed=7000, params=SceneParams(n_objects=(4, 4)))
    out = tmp_path / "report"
    argv = ["evaluate", str(lib.path), str(scenes), "-o", str(out), "--workers", "1", "--open-set"]
    assert main([*argv, "--max-novelty", "calibrated", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["calibration"]["library"]["thresholds"] == dict(lib.calibration_.thresholds)  # type: ignore[union-attr]
    assert doc["calibration"]["n_answers"] == doc["open_set"]["known"]["accepted"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["calibration"]["ece"] == doc["calibration"]["ece"]
    assert (out / "reliability.png").is_file() and "reliability.png" in (out / "summary.md").read_text()
    # an uncalibrated library: one line naming the library and the fix
    err = _fails(
        [
            "evaluate",
            str(library.path),
            str(scenes),
            "-o",
            str(tmp_path / "r2"),
            "--open-set",
            "--max-novelty",
            "calibrated",
        ],
        capsys,
    )
    assert "thor calibrate" in err and str(library.path) in err
    for bad in ("2", "calibrate", "nan"):
        _fails([*argv, "--max-novelty", bad], capsys, code=2)
