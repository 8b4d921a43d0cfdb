"""Tests of the on-disk library format: round trip, trusted types, integrity, atomic writes."""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import skops.io
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.base import BaseEstimator
from sklearn.calibration import CalibratedClassifierCV
from sklearn.exceptions import ConvergenceWarning
from sklearn.feature_selection import VarianceThreshold
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer, LabelBinarizer, StandardScaler
from sklearn.svm import SVC
from sklearn.tree import DecisionTreeClassifier

import thor
from thor.errors import (
    LibraryError,
    LibraryExistsError,
    LibraryFormatError,
    LibraryIntegrityError,
    LibraryParamsError,
    ThorValueError,
    UntrustedModelError,
)
from thor.library.format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    TRUSTED_TYPES,
    ModelKey,
    canonical_dump,
    load_library,
    read_manifest,
    verify_library,
    write_library,
)
from thor.library.format.models import TRUSTED_LOADERS, audit, dump_types
from thor.params import TopsParams

CLASSES = ["bowl", "mug", "can"]
N_SLICES = 2
GROUPS = ["front", "side", "top"]


def _data(n: int = 45, d: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.array(CLASSES * (n // len(CLASSES)))
    x = rng.normal(size=(len(y), d)) + np.arange(len(y))[:, None] % 3
    x[:, 0] = 1.0  # a constant feature, for VarianceThreshold to drop
    return x, y


def _svm() -> Pipeline:
    return Pipeline([("scale", StandardScaler()), ("svm", CalibratedClassifierCV(SVC(gamma="auto"), cv=3))])


def _mlp() -> Pipeline:
    return Pipeline(
        [("var", VarianceThreshold()), ("mlp", MLPClassifier(hidden_layer_sizes=(16, 8), max_iter=5, random_state=0))]
    )


def _fit(model: BaseEstimator, x: np.ndarray, y: np.ndarray) -> BaseEstimator:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter=5 on purpose
        model.fit(x, y)
    return model


@pytest.fixture(scope="module")
def fitted() -> dict[str, BaseEstimator]:
    x, y = _data()
    return {"svm": _fit(_svm(), x, y), "mlp": _fit(_mlp(), x, y)}


def _manifest(**extra: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "params": TopsParams().to_dict(),
        "classes": CLASSES,
        "n_slices": N_SLICES,
        "groups": GROUPS,
        "metrics": {f"{g}/{n}": {"accuracy": 0.5 + 0.1 * n} for g in GROUPS for n in (1, 2)},
        "rule_codes": {"bowl": 3, "mug": 5, "can": 6},
        "config": {"classifier": "svm+mlp", "view_step_deg": 5},
    }
    base.update(extra)
    return base


def _models(fitted: dict[str, BaseEstimator]) -> dict[ModelKey, BaseEstimator]:
    # Alternate the two kinds so every group holds both an SVM and an MLP file.
    return {(g, n): fitted["svm" if (i + n) % 2 else "mlp"] for i, g in enumerate(GROUPS) for n in (1, 2)}


def _write(path: Path, fitted: dict[str, BaseEstimator], **kwargs: Any) -> Path:
    return write_library(path, _manifest(), _models(fitted), **kwargs)


def _rewrite_manifest(lib: Path, mutate: Callable[[dict[str, Any]], None], *, fix_hash: bool = True) -> None:
    """Edit manifest.json; with ``fix_hash`` also update the sidecar (a consistent forgery)."""
    manifest = json.loads((lib / "manifest.json").read_text())
    mutate(manifest)
    text = (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
    (lib / "manifest.json").write_bytes(text)
    if fix_hash:
        (lib / "manifest.sha256").write_text(f"{hashlib.sha256(text).hexdigest()}  manifest.json\n")


def _siblings(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


# ---------------------------------------------------------------------------------- round trip


def test_round_trip_predictions_identical(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    assert _siblings(tmp_path) == ["lib"]
    manifest, models = load_library(lib, expected_params=TopsParams().to_dict())
    assert set(models) == set(_models(fitted))
    x, _ = _data(seed=1)
    for key, original in _models(fitted).items():
        loaded = models[key]
        assert type(loaded) is type(original)
        np.testing.assert_array_equal(loaded.predict(x), original.predict(x))
        np.testing.assert_array_equal(loaded.predict_proba(x), original.predict_proba(x))
    assert manifest["format"] == FORMAT_NAME and manifest["format_version"] == FORMAT_VERSION
    assert manifest["package_version"] == thor.__version__
    assert manifest["created"].endswith("+00:00")
    assert manifest["classes"] == CLASSES and manifest["rule_codes"] == _manifest()["rule_codes"]
    assert manifest["models"]["front/2"]["file"] == "models/front_02.skops"
    on_disk = sorted(p.relative_to(lib).as_posix() for p in lib.rglob("*") if p.is_file())
    assert on_disk == sorted([*manifest["files"], "manifest.json", "manifest.sha256"])
    for rel, digest in manifest["files"].items():
        assert hashlib.sha256((lib / rel).read_bytes()).hexdigest() == digest
    assert manifest == read_manifest(lib) == verify_library(lib)


def test_expected_params_accepts_tuples_and_lists(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    params = TopsParams().to_dict()
    params["pi_birth_range"] = tuple(params["pi_birth_range"])  # JSON turns tuples into lists
    load_library(lib, expected_params=params)


# ------------------------------------------------------------------------------- trusted types


def _types_of(model: BaseEstimator) -> tuple[set[str], set[str]]:
    return dump_types(skops.io.dumps(model), "test")


def test_trusted_types_are_sufficient_and_minimal() -> None:
    """Re-derive the list: the union of the types in the models the builder uses (SVM and MLP
    pipelines, string/int/object labels, float32/float64 features) is exactly TRUSTED_TYPES."""
    x, y = _data()
    found: set[str] = set()
    loaders: set[str] = set()
    for labels in (y, np.arange(len(y)) % 3, y.astype(object)):
        for features in (x, x.astype(np.float32)):
            for make in (_svm, _mlp):
                types, nodes = _types_of(_fit(make(), features, labels))
                found |= types
                loaders |= nodes
    assert found == set(TRUSTED_TYPES)
    # SVC's own (deprecated in scikit-learn 1.9) Platt scaling needs nothing more.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "The `probability` parameter was deprecated", FutureWarning)
        platt = _fit(Pipeline([("scale", StandardScaler()), ("svm", SVC(probability=True))]), x, y)
    assert _types_of(platt)[0] <= set(TRUSTED_TYPES)
    assert len(TRUSTED_TYPES) == len(set(TRUSTED_TYPES))
    assert loaders <= TRUSTED_LOADERS


def test_trusted_sklearn_names_resolve_to_the_public_classes() -> None:
    from sklearn.calibration import _CalibratedClassifier, _SigmoidCalibration
    from sklearn.neural_network._stochastic_optimizers import AdamOptimizer

    classes = [
        Pipeline,
        StandardScaler,
        VarianceThreshold,
        SVC,
        CalibratedClassifierCV,
        _CalibratedClassifier,
        _SigmoidCalibration,
        MLPClassifier,
        AdamOptimizer,
        LabelBinarizer,
        np.ndarray,
        np.float64,
        np.random.RandomState,
        dict,
        list,
        str,
        tuple,
    ]
    names = {f"{c.__module__}.{c.__qualname__}" for c in classes}
    assert names == set(TRUSTED_TYPES)


def test_untrusted_model_refused_at_load(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    """A DecisionTreeClassifier (which skops itself trusts by default) registered with a correct
    checksum verifies but is never loaded."""
    lib = _write(tmp_path / "lib", fitted)
    x, y = _data()
    data = skops.io.dumps(DecisionTreeClassifier(max_depth=2).fit(x, y))
    (lib / "models/top_01.skops").write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()

    def register(m: dict[str, Any]) -> None:
        m["files"]["models/top_01.skops"] = digest
        m["sizes"]["models/top_01.skops"] = len(data)
        m["models"]["top/1"]["sha256"] = digest

    _rewrite_manifest(lib, register)
    verify_library(lib)  # checksums are consistent ...
    with pytest.raises(UntrustedModelError, match=r"top_01\.skops.*sklearn\.tree\._classes\.DecisionTreeClassifier"):
        load_library(lib)  # ... but the type is not on the list


@pytest.mark.parametrize(
    ("model", "untrusted"),
    [
        (DecisionTreeClassifier(max_depth=1), "sklearn.tree._classes.DecisionTreeClassifier"),
        (Pipeline([("f", FunctionTransformer(np.sqrt)), ("svm", SVC())]), "FunctionTransformer"),
    ],
)
def test_untrusted_model_refused_at_write(
    tmp_path: Path, fitted: dict[str, BaseEstimator], model: BaseEstimator, untrusted: str
) -> None:
    x, y = _data()
    models = _models(fitted)
    models[("side", 2)] = model.fit(np.abs(x), y)
    with pytest.raises(UntrustedModelError, match=rf"side/2.*{untrusted}"):
        write_library(tmp_path / "lib", _manifest(), models)
    assert _siblings(tmp_path) == []


def test_untrusted_loader_refused() -> None:
    """A schema node using a loader outside the plain-data set (e.g. a function reference) is
    refused even when its type name is on the list."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(skops.io.dumps(StandardScaler())), "r") as src, zipfile.ZipFile(buf, "w") as dst:
        for name in src.namelist():
            content = src.read(name)
            if name == "schema.json":
                schema = json.loads(content)
                schema["content"]["content"]["copy"]["__loader__"] = "FunctionNode"
                content = json.dumps(schema).encode()
            dst.writestr(name, content)
    with pytest.raises(UntrustedModelError, match=r"loaders \['FunctionNode'\]"):
        audit(buf.getvalue(), "crafted.skops")


# ------------------------------------------------------------------------------- integrity


def test_flipped_byte_in_model_is_detected(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    target = lib / "models/side_02.skops"
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    for check in (verify_library, load_library):
        with pytest.raises(LibraryIntegrityError, match=r"models/side_02\.skops: sha256 .* does not match"):
            check(lib)


def test_truncated_model_is_detected(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    target = lib / "models/front_01.skops"
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 3])
    with pytest.raises(
        LibraryIntegrityError, match=rf"front_01\.skops: {len(data) // 3} bytes, expected {len(data)} \(truncated\)"
    ):
        load_library(lib)


def test_same_size_truncation_replaced_by_padding_is_detected(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    target = lib / "models/top_02.skops"
    data = target.read_bytes()
    target.write_bytes(data[:100] + b"\0" * (len(data) - 100))  # same size, zeroed tail
    with pytest.raises(LibraryIntegrityError, match=r"top_02\.skops: sha256"):
        verify_library(lib)


@pytest.fixture(scope="module")
def shared_lib(tmp_path_factory: pytest.TempPathFactory, fitted: dict[str, BaseEstimator]) -> Path:
    return _write(tmp_path_factory.mktemp("shared") / "lib", fitted)


@settings(max_examples=30, deadline=None)
@given(which=st.integers(0, 5), where=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_any_single_bit_flip_is_detected(shared_lib: Path, which: int, where: float, bit: int) -> None:
    target = sorted((shared_lib / "models").iterdir())[which]
    original = target.read_bytes()
    pos = int(where * len(original))
    flipped = bytearray(original)
    flipped[pos] ^= 1 << bit
    target.write_bytes(bytes(flipped))
    try:
        with pytest.raises(LibraryIntegrityError, match=target.name):
            verify_library(shared_lib)
    finally:
        target.write_bytes(original)
    verify_library(shared_lib)


def test_missing_model_file(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    (lib / "models/top_01.skops").unlink()
    with pytest.raises(LibraryIntegrityError, match=r"top_01\.skops: listed in the manifest but missing"):
        load_library(lib)


def test_unlisted_file_is_detected(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    (lib / "models/front_09.skops").write_bytes((lib / "models/front_01.skops").read_bytes())
    with pytest.raises(LibraryIntegrityError, match=r"not listed in the manifest: \['models/front_09\.skops'\]"):
        verify_library(lib)


def test_symlinked_model_is_refused(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    target = lib / "models/front_01.skops"
    outside = tmp_path / "outside.skops"
    outside.write_bytes(target.read_bytes())
    target.unlink()
    target.symlink_to(outside)
    with pytest.raises(LibraryIntegrityError, match=r"front_01\.skops: not a regular file"):
        verify_library(lib)


# ------------------------------------------------------------------------- manifest tampering


def test_edited_manifest_without_sidecar_update(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    _rewrite_manifest(lib, lambda m: m["params"].update(sigma1=0.2), fix_hash=False)
    with pytest.raises(LibraryIntegrityError, match=r"manifest\.json: sha256 .* manifest\.sha256"):
        load_library(lib)


def test_consistently_forged_params_caught_by_expected_params(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    _rewrite_manifest(lib, lambda m: m["params"].update(sigma1=0.2, pad_value=0.0))
    load_library(lib)  # without expectations the forgery is self-consistent
    with pytest.raises(LibraryParamsError, match=r"\['pad_value', 'sigma1'\].*sigma1: library 0\.2, expected 0\.1"):
        load_library(lib, expected_params=TopsParams().to_dict())


def test_params_missing_or_extra_keys(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    expected = TopsParams().to_dict()
    del expected["alpha"]
    expected["render"] = {"step_deg": 5}
    with pytest.raises(LibraryParamsError, match=r"\['alpha', 'render'\]"):
        load_library(lib, expected_params=expected)


def test_truncated_manifest(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    text = (lib / "manifest.json").read_bytes()
    (lib / "manifest.json").write_bytes(text[: len(text) // 2])
    with pytest.raises(LibraryIntegrityError, match=r"manifest\.json: sha256"):
        verify_library(lib)
    with pytest.raises(LibraryFormatError, match=r"manifest\.json: not valid JSON"):
        read_manifest(lib)


def test_missing_sidecar(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    (lib / "manifest.sha256").unlink()
    with pytest.raises(LibraryIntegrityError, match=r"manifest\.sha256: missing"):
        verify_library(lib)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda m: m.update(format_version=FORMAT_VERSION + 1), "newer than this thor supports"),
        (lambda m: m.update(format_version=FORMAT_VERSION - 1), "older than this thor reads"),
        (lambda m: m.update(format_version="1"), "expected the integer"),
        (lambda m: m.update(format="other-library"), "not a thor library"),
        (lambda m: m.pop("classes"), "missing required key 'classes'"),
        (lambda m: m["models"].pop("top/2"), r"missing \['top/2'\]"),
        (lambda m: m.update(n_slices=3), r"missing \['front/3', 'side/3', 'top/3'\]"),
        (lambda m: m["models"]["front/1"].update(file="models/side_01.skops"), "expected 'models/front_01.skops'"),
        (lambda m: m["files"].update({"../evil.skops": "0" * 64}), "not a plain relative path"),
        (lambda m: m["sizes"].pop("models/front_01.skops"), "'sizes' must give"),
    ],
)
def test_bad_manifest_is_refused(
    tmp_path: Path, fitted: dict[str, BaseEstimator], mutate: Callable[[dict[str, Any]], None], match: str
) -> None:
    lib = _write(tmp_path / "lib", fitted)
    _rewrite_manifest(lib, mutate)
    with pytest.raises(LibraryError, match=match) as info:
        load_library(lib)
    assert "manifest.json" in str(info.value) and "rebuild the library" in str(info.value)


def test_missing_library_and_manifest(tmp_path: Path) -> None:
    with pytest.raises(LibraryFormatError, match="no library directory here"):
        read_manifest(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LibraryFormatError, match=r"manifest\.json: missing"):
        load_library(tmp_path / "empty")


def test_errors_are_thor_value_errors() -> None:
    for cls in (LibraryExistsError, LibraryFormatError, LibraryIntegrityError, LibraryParamsError, UntrustedModelError):
        assert issubclass(cls, LibraryError) and issubclass(cls, ThorValueError)


# ----------------------------------------------------------------------- writing / atomicity


def test_crash_mid_write_leaves_nothing(
    tmp_path: Path, fitted: dict[str, BaseEstimator], monkeypatch: pytest.MonkeyPatch
) -> None:
    real_dumps = skops.io.dumps
    calls = {"n": 0}

    def crashing_dumps(obj: Any) -> bytes:
        calls["n"] += 1
        if calls["n"] > 1:
            raise RuntimeError("simulated crash while writing model 2")
        return real_dumps(obj)

    monkeypatch.setattr(skops.io, "dumps", crashing_dumps)
    with pytest.raises(RuntimeError, match="simulated crash"):
        _write(tmp_path / "lib", fitted)
    assert calls["n"] == 2
    assert _siblings(tmp_path) == []


def test_crash_during_overwrite_keeps_old_library(
    tmp_path: Path, fitted: dict[str, BaseEstimator], monkeypatch: pytest.MonkeyPatch
) -> None:
    lib = _write(tmp_path / "lib", fitted)
    before = read_manifest(lib)

    def failing_dumps(obj: Any) -> bytes:
        raise OSError("disk full")

    monkeypatch.setattr(skops.io, "dumps", failing_dumps)
    with pytest.raises(OSError, match="disk full"):
        _write(lib, fitted, overwrite=True)
    assert _siblings(tmp_path) == ["lib"]
    assert verify_library(lib) == before


def test_failed_rename_restores_old_library(
    tmp_path: Path, fitted: dict[str, BaseEstimator], monkeypatch: pytest.MonkeyPatch
) -> None:
    lib = _write(tmp_path / "lib", fitted)
    before = read_manifest(lib)
    real_rename = os.rename

    def rename(src: Any, dst: Any) -> None:
        if ".tmp-" in str(src):
            raise OSError("simulated rename failure")
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError, match="simulated rename failure"):
        _write(lib, fitted, overwrite=True)
    monkeypatch.undo()
    assert _siblings(tmp_path) == ["lib"]
    assert verify_library(lib) == before


def test_target_appearing_during_write_is_left_alone(
    tmp_path: Path, fitted: dict[str, BaseEstimator], monkeypatch: pytest.MonkeyPatch
) -> None:
    real_dumps = skops.io.dumps
    other = tmp_path / "lib"

    def racing_dumps(obj: Any) -> bytes:
        if not other.exists():  # another writer finishes first
            other.mkdir()
            (other / "theirs.txt").write_text("theirs")
        return real_dumps(obj)

    monkeypatch.setattr(skops.io, "dumps", racing_dumps)
    with pytest.raises(LibraryExistsError, match="appeared while the library was being written"):
        _write(other, fitted)
    assert _siblings(tmp_path) == ["lib"]
    assert _siblings(other) == ["theirs.txt"]


def test_overwrite_semantics(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    lib = _write(tmp_path / "lib", fitted)
    with pytest.raises(LibraryExistsError, match=rf"{lib}.*already exists.*overwrite=True"):
        _write(lib, fitted)
    new = _manifest(classes=["a", "b", "c"])
    write_library(lib, new, _models(fitted), overwrite=True)
    assert load_library(lib)[0]["classes"] == ["a", "b", "c"]
    assert _siblings(tmp_path) == ["lib"]


def test_overwrite_refuses_a_directory_that_is_not_a_library(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    precious = tmp_path / "data"
    precious.mkdir()
    (precious / "thesis.tex").write_text("do not delete")
    with pytest.raises(LibraryExistsError, match="not a thor library"):
        _write(precious, fitted, overwrite=True)
    assert (precious / "thesis.tex").read_text() == "do not delete"
    assert _siblings(tmp_path) == ["data"]


@pytest.mark.parametrize(
    ("manifest", "match"),
    [
        (_manifest(format="x"), r"\['format'\] are written by write_library"),
        (_manifest(metrics={"front/1": float("nan")}), "is not a finite number"),
        (_manifest(config={"range": (1, 2)}), "is a tuple, not a JSON value"),
        (_manifest(classes=["a", "a"]), "distinct"),
        (_manifest(groups=["front", "back"]), "'groups'"),
        (_manifest(n_slices=3), r"missing \['front/3', 'side/3', 'top/3'\]"),
    ],
)
def test_write_validates_manifest(
    tmp_path: Path, fitted: dict[str, BaseEstimator], manifest: dict[str, Any], match: str
) -> None:
    with pytest.raises(LibraryFormatError, match=match):
        write_library(tmp_path / "lib", manifest, _models(fitted))
    assert _siblings(tmp_path) == []


def test_write_validates_models(tmp_path: Path, fitted: dict[str, BaseEstimator]) -> None:
    models: dict[Any, Any] = dict(_models(fitted))
    models[("back", 1)] = fitted["svm"]
    with pytest.raises(LibraryFormatError, match="model key"):
        write_library(tmp_path / "lib", _manifest(), models)
    models = dict(_models(fitted))
    models[("front", 1)] = "not a model"
    with pytest.raises(LibraryFormatError, match="front/1 is a str"):
        write_library(tmp_path / "lib", _manifest(), models)
    assert _siblings(tmp_path) == []


# --------------------------------------------------------------------------- canonical model bytes
@pytest.mark.parametrize("kind", ["svm", "mlp"])
def test_model_files_depend_on_the_model_alone(kind: str) -> None:
    import pickle
    import time

    x, y = _data()
    a = _fit(_svm() if kind == "svm" else _mlp(), x, y)
    b = _fit(_svm() if kind == "svm" else _mlp(), x, y)  # a second fit: other object ids
    first = canonical_dump(a)
    time.sleep(1.1)  # zip stamps have 2 s resolution: make the clock move on
    assert canonical_dump(b) == first
    assert canonical_dump(pickle.loads(pickle.dumps(a))) == first  # as a model from a worker process
    assert skops.io.dumps(a) != skops.io.dumps(b)  # what the canonical form is for
    back = skops.io.loads(first, trusted=list(TRUSTED_TYPES))
    np.testing.assert_array_equal(back.predict_proba(x), a.predict_proba(x))
