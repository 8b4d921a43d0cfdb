"""The on-disk format of a trained THOR library (the library of paper Sec. IV-C; the format is this
package's own): a safe, versioned, verified directory.

Layout of a library directory::

    manifest.json          format name/version, package version, creation time, the builder's
                           fields (params, classes, n_slices, groups, metrics, rule_codes,
                           config), the model table and the sha256 + size of every other file
    manifest.sha256        sha256 of manifest.json's exact bytes (``sha256sum -c`` format)
    models/front_03.skops  one skops file per (group, n_slices) model
    novelty/front_03.npz   optional numeric arrays beside a model (uncompressed npz, no pickle;
                           write_library(arrays=...), load_arrays), e.g. the Mahalanobis
                           statistics of thor.library.novelty that the manifest's "novelty" names

Safety and integrity:

- Models are stored with :mod:`skops.io` (never pickle) and are loaded only if *every* node of
  the file's schema is of a type in :data:`TRUSTED_TYPES`, an explicit, minimal list (skops's own
  default trust list, which admits every scikit-learn estimator, is not relied on), and uses
  one of the plain skops loaders in ``TRUSTED_LOADERS`` (no function, method or ``__reduce__``
  nodes).  The same check runs when the library is written, so an unloadable library is never
  produced.
- The manifest cannot hold its own hash, so manifest tampering is detected in three layers:
  the ``manifest.sha256`` sidecar catches any edit or truncation of ``manifest.json``
  (accidental corruption, or an edit that forgot the sidecar); the manifest's schema is then
  validated strictly (types, model table consistent with groups x 1..n_slices, safe relative
  paths); and :func:`load_library`'s ``expected_params`` catches a library built (or edited) for
  other parameters.  A deliberate attacker who rewrites manifest and sidecar together can swap
  files, but can never make loading execute code: that is what the trusted-type audit is for.
- Every file except the manifest and its sidecar is listed with its sha256 and size; a file
  missing, shorter/longer (truncated), changed, or not listed at all fails verification.  Model
  bytes are read once and the same bytes are hashed, audited and loaded (no check-then-use gap).
- :func:`write_library` builds the directory in a locked staging sibling, fsyncs it, and renames
  it into place (replacing a library through :class:`thor._io.StagedOutput`'s journaled swap),
  so a crash never leaves a partial library at the target path, nor no library at all: the
  next open or write (:func:`thor._io.recover_output`, run by :func:`read_manifest`,
  :func:`verify_library` and :func:`write_library`) finishes an interrupted replacement and
  deletes the staging folders of dead writers.

Why one module of ~750 lines: writer, reader and verifier share one schema (the manifest's
fields and the model table), one trusted-type audit and one checksum discipline; a version
bump must change all of them together, and split over files they could drift apart.  The
generic file-writing primitives live in :mod:`thor._io`.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
import re
import sys
import zipfile
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import sklearn
import skops
import skops.io
from sklearn.base import BaseEstimator
from skops.io.exceptions import UntrustedTypesFoundException

from thor._files import brief, check_zip
from thor._io import StagedOutput, recover_output, write_new_file
from thor.errors import (
    LibraryExistsError,
    LibraryFormatError,
    LibraryIntegrityError,
    LibraryParamsError,
    UntrustedModelError,
)
from thor.synthetic.views import GROUPS

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "is_thor_library",
    "MANIFEST_NAME",
    "MANIFEST_HASH_NAME",
    "TRUSTED_TYPES",
    "ModelKey",
    "model_file_name",
    "canonical_dump",
    "write_library",
    "read_manifest",
    "verify_library",
    "load_library",
    "load_arrays",
]

FORMAT_NAME = "thor-library"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
MANIFEST_HASH_NAME = "manifest.sha256"

ModelKey = tuple[str, int]

#: Every type a library model file may contain, by skops's fully-qualified name (defining
#: module + qualified name).  Derived empirically (scikit-learn 1.9.1, skops 0.16.0, numpy 2.4):
#: fit Pipeline(StandardScaler, [VarianceThreshold,] CalibratedClassifierCV(SVC)) and
#: Pipeline(VarianceThreshold|StandardScaler, MLPClassifier(solver='adam')) on float32/float64
#: features with int, str and object labels, dump with skops and collect the ``__module__`` +
#: ``__class__`` of every schema node.  ``tests/test_library_format.py`` re-derives the set and
#: requires it to equal this tuple exactly (sufficient and minimal), and checks that each
#: scikit-learn name still resolves to the public class it stands for.
TRUSTED_TYPES: tuple[str, ...] = (
    # containers and scalars of the skops schema itself
    "builtins.dict",
    "builtins.list",
    "builtins.str",
    "builtins.tuple",
    # numpy: arrays (loaded with allow_pickle=False), float64 scalars, MLP's RandomState
    "numpy.ndarray",
    "numpy.float64",
    "numpy.random.mtrand.RandomState",
    # scikit-learn estimators of the SVM and MLP classifiers (paper Sec. VI-A3)
    "sklearn.pipeline.Pipeline",
    "sklearn.preprocessing._data.StandardScaler",
    "sklearn.feature_selection._variance_threshold.VarianceThreshold",
    "sklearn.svm._classes.SVC",
    "sklearn.calibration.CalibratedClassifierCV",
    "sklearn.calibration._CalibratedClassifier",
    "sklearn.calibration._SigmoidCalibration",
    "sklearn.neural_network._multilayer_perceptron.MLPClassifier",
    "sklearn.neural_network._stochastic_optimizers.AdamOptimizer",
    "sklearn.preprocessing._label.LabelBinarizer",
)

#: skops node loaders a model file may use: plain data, arrays and estimator objects restored
#: from their ``__dict__``.  Function, method, operator, ``__reduce__`` and other nodes are refused.
TRUSTED_LOADERS: frozenset[str] = frozenset(
    {"ObjectNode", "DictNode", "ListNode", "TupleNode", "JsonNode", "TypeNode", "NdArrayNode", "RandomStateNode"}
)

#: Keys the builder must supply, and their JSON types.
_BUILDER_KEYS: dict[str, tuple[type, ...]] = {
    "params": (dict,),
    "classes": (list,),
    "n_slices": (int,),
    "groups": (list,),
    "metrics": (dict,),
    "rule_codes": (dict, list),
    "config": (dict,),
}
#: Keys :func:`write_library` adds (the builder must not supply them).
FORMAT_KEYS: tuple[str, ...] = (
    "format",
    "format_version",
    "package_version",
    "created",
    "software",
    "models",
    "files",
    "sizes",
)
#: Bounds checked before anything is built from a manifest's declared counts: the most
#: slices per descriptor (the model table has ``len(groups) * n_slices`` entries; real
#: libraries use 5-40), the most classes, the largest manifest (bytes) and the most files.
MAX_N_SLICES = 1000
MAX_CLASSES = 10_000
MAX_MANIFEST_BYTES = 16 * 2**20
MAX_FILES = 10_000
#: The largest ``schema.json`` of a skops model file (bytes, declared uncompressed size);
#: the models thor writes have schemas of a few kB.
MAX_SCHEMA_BYTES = 16 * 2**20
_SHA256_RE = re.compile(r"[0-9a-f]{64}")
_MODEL_KEY_RE = re.compile(r"(front|side|top)/([1-9][0-9]*)")
_REBUILD = "rebuild the library"


# --------------------------------------------------------------------------------------------
# small helpers


def model_file_name(key: ModelKey) -> str:
    """Relative path of a model's file inside the library, e.g. ``models/front_03.skops``."""
    group, n = _check_key(key, "model key")
    return f"models/{group}_{n:02d}.skops"


def _key_str(key: ModelKey) -> str:
    return f"{key[0]}/{key[1]}"


def _check_key(key: object, where: str) -> ModelKey:
    if not (
        isinstance(key, tuple)
        and len(key) == 2
        and isinstance(key[0], str)
        and key[0] in GROUPS
        and isinstance(key[1], int)
        and not isinstance(key[1], bool)
        and key[1] >= 1
    ):
        raise LibraryFormatError(
            f"{where} {key!r}: expected a (group, n_slices) tuple with group in {list(GROUPS)} "
            "and an integer n_slices >= 1"
        )
    return key[0], key[1]


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_problem(obj: object, where: str) -> str | None:
    """Why ``obj`` does not survive a strict JSON round trip unchanged, or None."""
    if obj is None or isinstance(obj, (str, bool, int)):
        return None
    if isinstance(obj, float):
        return None if math.isfinite(obj) else f"{where} = {obj!r} is not a finite number"
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            problem = _json_problem(v, f"{where}[{i}]")
            if problem:
                return problem
        return None
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                return f"{where} has a non-string key {k!r}"
            problem = _json_problem(v, f"{where}[{k!r}]")
            if problem:
                return problem
        return None
    return f"{where} is a {type(obj).__name__}, not a JSON value (dict/list/str/int/float/bool/None)"


def dump_types(data: bytes, where: str) -> tuple[set[str], set[str]]:
    """The fully-qualified types and the loaders of every node in a skops dump's schema.

    Only the zip directory and ``schema.json`` are read (plain JSON): nothing is imported or
    constructed.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            # Declared sizes first: zipfile never inflates a member past its declared size.
            check_zip(archive, len(data), f"{where} ({_REBUILD})", error=LibraryIntegrityError)
            declared = archive.getinfo("schema.json").file_size
            if declared > MAX_SCHEMA_BYTES:
                raise LibraryIntegrityError(
                    f"{where}: schema.json declares {declared} bytes, more than the {MAX_SCHEMA_BYTES} "
                    f"a thor model's schema may have; {_REBUILD}"
                )
            schema = json.loads(archive.read("schema.json"))
    except RecursionError:
        raise LibraryIntegrityError(f"{where}: schema.json is nested too deeply; {_REBUILD}") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as exc:
        raise LibraryIntegrityError(f"{where}: not a readable skops file ({exc}); {_REBUILD}") from exc
    types: set[str] = set()
    loaders: set[str] = set()
    stack: list[Any] = [schema]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            if "__loader__" in node or "__module__" in node or "__class__" in node:
                module, cls, loader = node.get("__module__"), node.get("__class__"), node.get("__loader__")
                types.add(
                    f"{module}.{cls}"
                    if isinstance(module, str) and isinstance(cls, str)
                    else f"<malformed node {module!r}.{cls!r}>"
                )
                loaders.add(loader if isinstance(loader, str) else f"<malformed loader {loader!r}>")
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return types, loaders


def audit(data: bytes, where: str) -> None:
    """Raise :class:`UntrustedModelError` unless every node type and loader is trusted."""
    types, loaders = dump_types(data, where)
    bad_types = sorted(types - set(TRUSTED_TYPES))
    bad_loaders = sorted(loaders - TRUSTED_LOADERS)
    if bad_types or bad_loaders:
        parts = []
        if bad_types:
            parts.append(f"untrusted types {bad_types}")
        if bad_loaders:
            parts.append(f"untrusted skops loaders {bad_loaders}")
        raise UntrustedModelError(
            f"{where}: holds {' and '.join(parts)}; only thor.library.format.TRUSTED_TYPES "
            f"({len(TRUSTED_TYPES)} types) may be loaded.  The file was not loaded; {_REBUILD} "
            "with the supported SVM/MLP classifiers"
        )


#: The time stamp of every member of a model file (the zip format's epoch): see :func:`canonical_dump`.
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def canonical_dump(model: BaseEstimator) -> bytes:
    """The skops file of ``model``, as bytes that depend on the model alone.

    ``skops.io.dumps`` names schema nodes and array members by Python object ids and stamps
    each zip member with the current time, so two dumps of one model never match.  Here the
    ids are renumbered 1, 2, ... in order of first appearance in ``schema.json`` (a bijection:
    skops uses them only to restore shared references), the array members renamed to match,
    and every member dated at the zip epoch: a library built twice, or on a cluster, is the
    same file for file (the sha256 in the manifest).

    skops also records which schema nodes are one Python object, and that sharing depends on
    the model's history: a fresh fit shares constant floats such as ``beta_1 = momentum =
    0.9``, a model that came back from a worker process (pickled on the way) does not.  The
    model is therefore dumped from an in-memory pickle copy, whose sharing is pickle's own
    (numbers never shared, strings, containers and arrays as in the model) wherever the model
    was made.  Nothing is pickled to disk."""
    model = pickle.loads(pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL))  # noqa: S301 -- our own object
    raw = skops.io.dumps(model)
    with zipfile.ZipFile(io.BytesIO(raw)) as src:
        schema = json.loads(src.read("schema.json"))
        ids: dict[int, int] = {}

        def number(old: int) -> int:
            return ids.setdefault(old, len(ids) + 1)

        def renumber(node: Any) -> Any:
            if isinstance(node, dict):
                out: dict[str, Any] = {}
                for k, v in node.items():
                    if k == "__id__" and isinstance(v, int):
                        out[k] = number(v)
                    elif k == "file" and isinstance(v, str) and v.endswith(".npy") and v[:-4].isdigit():
                        out[k] = f"{number(int(v[:-4]))}.npy"
                    else:
                        out[k] = renumber(v)
                return out
            if isinstance(node, list):
                return [renumber(v) for v in node]
            return node

        schema_bytes = json.dumps(renumber(schema), indent=2).encode("utf-8")
        arrays = []
        for info in src.infolist():
            name = info.filename
            if name == "schema.json":
                head = (name, info.compress_type, schema_bytes)
                continue
            if name.endswith(".npy") and name[:-4].isdigit():
                if int(name[:-4]) not in ids:
                    raise LibraryFormatError(
                        f"skops dump of {type(model).__name__}: member {name} is not in its schema"
                    )
                name = f"{ids[int(name[:-4])]}.npy"
            arrays.append((name, info.compress_type, src.read(info)))
    return _stable_zip([head, *sorted(arrays)])


def _stable_zip(members: list[tuple[str, int, bytes]]) -> bytes:
    """A zip of ``(name, compression, data)`` members in the given order, each dated at the zip
    epoch with fixed permissions: bytes that depend on the members alone."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for name, compression, data in members:
            info = zipfile.ZipInfo(name, date_time=_ZIP_EPOCH)
            info.compress_type = compression
            info.external_attr = 0o644 << 16
            dst.writestr(info, data)
    return out.getvalue()


def _manifest_bytes(manifest: Mapping[str, Any]) -> bytes:
    return (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode("utf-8")


def _safe_relpath(rel: object, where: str) -> str:
    """Check that a manifest path is a plain relative POSIX path inside the library."""
    if not isinstance(rel, str) or not rel:
        raise LibraryFormatError(f"{where}: file path {rel!r} is not a non-empty string; {_REBUILD}")
    pure = PurePosixPath(rel)
    if (
        pure.is_absolute()
        or "\\" in rel
        or any(part in ("", ".", "..") for part in rel.split("/"))
        or str(pure) != rel
        or rel in (MANIFEST_NAME, MANIFEST_HASH_NAME)
    ):
        raise LibraryIntegrityError(
            f"{where}: file path {rel!r} is not a plain relative path inside the library "
            f"(no '..', no absolute path, not the manifest); {_REBUILD}"
        )
    return rel


# --------------------------------------------------------------------------------------------
# manifest schema


def _check_builder_fields(manifest: Mapping[str, Any], where: str) -> None:
    for key, types in _BUILDER_KEYS.items():
        if key not in manifest:
            raise LibraryFormatError(f"{where}: missing required key {key!r}; {_REBUILD}")
        value = manifest[key]
        if not isinstance(value, types) or isinstance(value, bool):
            names = " or ".join(t.__name__ for t in types)
            raise LibraryFormatError(f"{where}: {key!r} is a {type(value).__name__}, expected {names}; {_REBUILD}")
    classes = manifest["classes"]
    if (
        not classes
        or len(classes) > MAX_CLASSES
        or not all(isinstance(c, str) and c for c in classes)
        or len(set(classes)) != len(classes)
    ):
        raise LibraryFormatError(
            f"{where}: 'classes' = {brief(classes)} must be a non-empty list of at most {MAX_CLASSES} "
            f"distinct non-empty strings; {_REBUILD}"
        )
    if not 1 <= manifest["n_slices"] <= MAX_N_SLICES:
        raise LibraryFormatError(
            f"{where}: 'n_slices' = {brief(manifest['n_slices'])} must be in 1..{MAX_N_SLICES}; {_REBUILD}"
        )
    groups = manifest["groups"]
    if not groups or not all(isinstance(g, str) and g in GROUPS for g in groups) or len(set(groups)) != len(groups):
        raise LibraryFormatError(
            f"{where}: 'groups' = {brief(groups)} must be a non-empty list of distinct names from "
            f"{list(GROUPS)}; {_REBUILD}"
        )


def _expected_keys(manifest: Mapping[str, Any]) -> list[ModelKey]:
    return [(g, n) for g in manifest["groups"] for n in range(1, manifest["n_slices"] + 1)]


def _validate_manifest(manifest: object, where: str) -> dict[str, Any]:
    """Strict schema check of a parsed manifest (format keys already checked)."""
    if not isinstance(manifest, dict):
        raise LibraryFormatError(f"{where}: top level is a {type(manifest).__name__}, expected an object; {_REBUILD}")
    _check_builder_fields(manifest, where)
    for key, types in (
        ("package_version", str),
        ("created", str),
        ("software", dict),
        ("models", dict),
        ("files", dict),
        ("sizes", dict),
    ):
        if not isinstance(manifest.get(key), types):
            raise LibraryFormatError(f"{where}: {key!r} missing or not a {types.__name__}; {_REBUILD}")
    files: dict[str, Any] = manifest["files"]
    sizes: dict[str, Any] = manifest["sizes"]
    if len(files) > MAX_FILES:
        raise LibraryFormatError(f"{where}: lists {len(files)} files, more than {MAX_FILES}; {_REBUILD}")
    for rel, digest in files.items():
        _safe_relpath(rel, where)
        if not (isinstance(digest, str) and _SHA256_RE.fullmatch(digest)):
            raise LibraryFormatError(
                f"{where}: files[{brief(rel)}] = {brief(digest)} is not a sha256 hex digest; {_REBUILD}"
            )
    if set(sizes) != set(files) or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in sizes.values()
    ):
        raise LibraryFormatError(
            f"{where}: 'sizes' must give a non-negative byte count for exactly the files in 'files'; {_REBUILD}"
        )
    expected = {_key_str(k): model_file_name(k) for k in _expected_keys(manifest)}
    models: dict[str, Any] = manifest["models"]
    if set(models) != set(expected):
        missing = sorted(set(expected) - set(models))
        extra = sorted(set(models) - set(expected))
        raise LibraryFormatError(
            f"{where}: model table does not match groups {manifest['groups']} x n_slices "
            f"1..{manifest['n_slices']} (missing {missing}, unexpected {extra}); {_REBUILD}"
        )
    for key_s, entry in models.items():
        if not (isinstance(entry, dict) and set(entry) == {"file", "sha256"}):
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] = {brief(entry)}: expected {{'file': ..., 'sha256': ...}}; {_REBUILD}"
            )
        if entry["file"] != expected[key_s]:
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] file is {entry['file']!r}, expected {expected[key_s]!r}; {_REBUILD}"
            )
        if files.get(entry["file"]) != entry["sha256"]:
            raise LibraryFormatError(
                f"{where}: models[{key_s!r}] sha256 disagrees with files[{entry['file']!r}]; {_REBUILD}"
            )
    return manifest


# --------------------------------------------------------------------------------------------
# writing


def is_thor_library(path: Path) -> bool:
    """Whether ``path`` is a directory whose manifest names this format (any version)."""
    manifest_path = path / MANIFEST_NAME
    if not (path.is_dir() and not path.is_symlink() and manifest_path.is_file()):
        return False
    try:
        if manifest_path.stat().st_size > MAX_MANIFEST_BYTES:
            return False
        data = json.loads(manifest_path.read_bytes())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and data.get("format") == FORMAT_NAME


def write_library(
    path: str | os.PathLike[str],
    manifest: dict[str, Any],
    models: Mapping[ModelKey, BaseEstimator],
    *,
    overwrite: bool = False,
    arrays: Mapping[str, Mapping[str, np.ndarray[Any, Any]]] | None = None,
) -> Path:
    """Write a library directory atomically and return its path.

    ``manifest`` is the builder's JSON-able dict (at least ``params``, ``classes``,
    ``n_slices``, ``groups``, ``metrics``, ``rule_codes``, ``config``); ``models`` must hold
    exactly one fitted estimator per ``(group, n)`` for ``group`` in ``manifest['groups']`` and
    ``n`` in ``1..manifest['n_slices']``.  Each model is dumped with skops and audited against
    :data:`TRUSTED_TYPES` before anything reaches the target.  If ``path`` exists,
    ``overwrite=False`` raises :class:`LibraryExistsError`; ``overwrite=True`` replaces it only
    if it is a thor library (never an arbitrary directory), with the old one moved aside first.

    ``arrays`` maps relative paths (``<folder>/<name>.npz``, outside ``models/``) to named
    numeric arrays, written as uncompressed ``.npz`` files and listed with their sha256 and
    size like the models (read back with :func:`load_arrays`); what they mean is a builder
    field's business (e.g. the ``"novelty"`` key, :mod:`thor.library.novelty`).
    """
    target = Path(path).absolute()
    where = f"library {target}"
    if not isinstance(manifest, dict):
        raise LibraryFormatError(f"{where}: manifest is a {type(manifest).__name__}, expected a dict")
    reserved = sorted(set(manifest) & set(FORMAT_KEYS))
    if reserved:
        raise LibraryFormatError(
            f"{where}: manifest keys {reserved} are written by write_library; remove them from the builder's manifest"
        )
    _check_builder_fields(manifest, f"{where}: manifest")
    problem = _json_problem(manifest, "manifest")
    if problem:
        raise LibraryFormatError(
            f"{where}: {problem}; the manifest must be plain JSON (use lists for tuples, None for missing numbers)"
        )
    keys = [_check_key(k, f"{where}: model key") for k in models]
    expected = _expected_keys(manifest)
    if sorted(keys) != sorted(expected):
        raise LibraryFormatError(
            f"{where}: models {sorted(_key_str(k) for k in keys)} do not match groups "
            f"{manifest['groups']} x n_slices 1..{manifest['n_slices']} "
            f"(missing {sorted(_key_str(k) for k in set(expected) - set(keys))}, unexpected "
            f"{sorted(_key_str(k) for k in set(keys) - set(expected))})"
        )
    for key, model in models.items():
        if not isinstance(model, BaseEstimator):
            raise LibraryFormatError(
                f"{where}: model {_key_str(key)} is a {type(model).__name__}, expected a scikit-learn estimator"
            )
    blobs = _array_files(arrays or {}, where)
    recover_output(target)  # finish or roll back an interrupted replacement first
    existed = target.exists() or target.is_symlink()
    if existed:
        if not overwrite:
            raise LibraryExistsError(f"{target} already exists; choose another path, delete it, or pass overwrite=True")
        if not is_thor_library(target):
            raise LibraryExistsError(
                f"{target} exists and is not a thor library (no {MANIFEST_NAME} with format "
                f"{FORMAT_NAME!r}); refusing to replace it even with overwrite=True"
            )
    parent = target.parent
    if not parent.is_dir():
        raise LibraryExistsError(f"{where}: parent directory {parent} does not exist; create it first")

    with StagedOutput(target) as staged:
        assert staged.path is not None
        tmp = staged.path
        files: dict[str, str] = {}
        sizes: dict[str, int] = {}
        table: dict[str, dict[str, str]] = {}
        for key in sorted(keys):
            rel = model_file_name(key)
            data = canonical_dump(models[key])
            audit(data, f"{where}: model {_key_str(key)} ({type(models[key]).__name__})")
            write_new_file(tmp / rel, data)
            files[rel] = _sha256(data)
            sizes[rel] = len(data)
            table[_key_str(key)] = {"file": rel, "sha256": files[rel]}
        for rel, data in sorted(blobs.items()):
            write_new_file(tmp / rel, data)
            files[rel] = _sha256(data)
            sizes[rel] = len(data)
        full = dict(manifest)
        full.update(
            format=FORMAT_NAME,
            format_version=FORMAT_VERSION,
            package_version=_package_version(),
            created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
            software={
                "python": sys.version.split()[0],
                "numpy": np.__version__,
                "scikit-learn": sklearn.__version__,
                "skops": skops.__version__,
            },
            models=table,
            files=files,
            sizes=sizes,
        )
        _validate_manifest(full, f"{where}: manifest")
        text = _manifest_bytes(full)
        write_new_file(tmp / MANIFEST_NAME, text)
        write_new_file(tmp / MANIFEST_HASH_NAME, f"{_sha256(text)}  {MANIFEST_NAME}\n".encode("ascii"))
        try:
            staged.publish(replace=existed, replaceable=_replace_veto)
        except FileExistsError as exc:
            if existed:
                raise LibraryExistsError(
                    f"{target} changed while the library was being written and is no longer a thor "
                    "library; it was left untouched and nothing was written"
                ) from exc
            raise LibraryExistsError(
                f"{target} appeared while the library was being written (another writer?); "
                "it was left untouched and nothing was written"
            ) from exc
    return target


_ARRAY_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: Largest array file (bytes) a library may list.
MAX_ARRAY_FILE_BYTES = 2**30


def _array_files(arrays: Mapping[str, Mapping[str, Any]], where: str) -> dict[str, bytes]:
    """The bytes of each ``.npz`` file of ``write_library``'s ``arrays``, checked."""
    out: dict[str, bytes] = {}
    for rel, named in arrays.items():
        _safe_relpath(rel, f"{where}: array file")
        if not rel.endswith(".npz") or rel.startswith("models/") or "/" not in rel:
            raise LibraryFormatError(f"{where}: array file {rel!r} must be '<folder>/<name>.npz' outside models/")
        if not isinstance(named, Mapping) or not named:
            raise LibraryFormatError(f"{where}: array file {rel!r} must map array names to arrays")
        checked = {}
        for name, arr in named.items():
            if not (isinstance(name, str) and _ARRAY_NAME_RE.fullmatch(name)):
                raise LibraryFormatError(f"{where}: array file {rel!r}: array name {name!r} is not an identifier")
            if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "biuf":
                raise LibraryFormatError(
                    f"{where}: array file {rel!r}: {name!r} is a {type(arr).__name__}"
                    f"{'' if not isinstance(arr, np.ndarray) else ' of ' + str(arr.dtype)}, expected a numeric ndarray"
                )
            checked[name] = arr
        out[rel] = _npz_bytes(checked)
    return out


def _npz_bytes(arrays: Mapping[str, np.ndarray[Any, Any]]) -> bytes:
    """An uncompressed ``.npz`` (what :func:`numpy.load` reads) whose bytes depend on the
    arrays alone: members in name order with a fixed timestamp (``numpy.savez`` stamps the
    time of writing), so a library's files are the same whenever and wherever it is built."""
    members = []
    for name in sorted(arrays):
        member = io.BytesIO()
        np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
        members.append((f"{name}.npy", zipfile.ZIP_STORED, member.getvalue()))
    return _stable_zip(members)


def load_arrays(
    path: str | os.PathLike[str], manifest: Mapping[str, Any]
) -> dict[str, dict[str, np.ndarray[Any, Any]]]:
    """The named arrays of every ``.npz`` file the (verified) ``manifest`` of the library at
    ``path`` lists: each file's bytes are read once, checked against its sha256 and size, and
    loaded with ``allow_pickle=False`` (never executing anything)."""
    root = Path(path)
    out: dict[str, dict[str, np.ndarray[Any, Any]]] = {}
    model_files = {entry["file"] for entry in manifest["models"].values()}
    for rel in sorted(manifest["files"]):
        if rel in model_files or not rel.endswith(".npz"):
            continue
        size = manifest["sizes"][rel]
        if size > MAX_ARRAY_FILE_BYTES:
            raise LibraryIntegrityError(
                f"{root / rel}: {size} bytes, more than the {MAX_ARRAY_FILE_BYTES} an array file may have; {_REBUILD}"
            )
        data = _check_file(root, rel, manifest["files"][rel], size)
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                check_zip(archive, len(data), f"{root / rel} ({_REBUILD})", error=LibraryIntegrityError)
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                out[rel] = {name: npz[name] for name in npz.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
            raise LibraryIntegrityError(f"{root / rel}: not a readable .npz file ({exc}); {_REBUILD}") from exc
    return out


def _replace_veto(target: Path) -> str | None:
    """Why ``target`` may not be replaced by a library (checked under the swap lock), or None."""
    return None if is_thor_library(target) else "is no longer a thor library"


def _package_version() -> str:
    import thor

    return str(thor.__version__)


# --------------------------------------------------------------------------------------------
# reading


def _read_manifest_bytes(root: Path) -> bytes:
    manifest_path = root / MANIFEST_NAME
    if not root.is_dir():
        raise LibraryFormatError(
            f"{root}: no library directory here (expected a directory holding {MANIFEST_NAME}); "
            f"check the path or {_REBUILD}"
        )
    try:
        size = manifest_path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise LibraryFormatError(
                f"{manifest_path}: {size} bytes, more than the {MAX_MANIFEST_BYTES} a manifest may have; {_REBUILD}"
            )
        return manifest_path.read_bytes()
    except FileNotFoundError as exc:
        raise LibraryFormatError(
            f"{manifest_path}: missing; {root} is not a complete thor library; {_REBUILD}"
        ) from exc
    except OSError as exc:
        raise LibraryFormatError(f"{manifest_path}: cannot be read ({exc}); {_REBUILD}") from exc


def _parse_manifest(data: bytes, manifest_path: Path) -> dict[str, Any]:
    def _reject_constant(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    try:
        parsed = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
    except RecursionError:
        raise LibraryFormatError(f"{manifest_path}: nested too deeply; {_REBUILD}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise LibraryFormatError(
            f"{manifest_path}: not valid JSON ({exc}); the file is damaged or truncated; {_REBUILD}"
        ) from exc
    if not isinstance(parsed, dict):
        raise LibraryFormatError(
            f"{manifest_path}: top level is a {type(parsed).__name__}, expected an object; {_REBUILD}"
        )
    fmt = parsed.get("format")
    if fmt != FORMAT_NAME:
        raise LibraryFormatError(
            f"{manifest_path}: format is {fmt!r}, expected {FORMAT_NAME!r}; this is not a thor library; {_REBUILD}"
        )
    version = parsed.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise LibraryFormatError(
            f"{manifest_path}: format_version is {version!r}, expected the integer {FORMAT_VERSION}; {_REBUILD}"
        )
    if version > FORMAT_VERSION:
        raise LibraryFormatError(
            f"{manifest_path}: format_version {version} is newer than this thor supports "
            f"({FORMAT_VERSION}); upgrade thor or {_REBUILD} with this version"
        )
    if version < FORMAT_VERSION:
        raise LibraryFormatError(
            f"{manifest_path}: format_version {version} is older than this thor reads ({FORMAT_VERSION}); {_REBUILD}"
        )
    return _validate_manifest(parsed, str(manifest_path))


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse ``manifest.json`` of the library at ``path`` and check its format name, version
    and schema (checksums are :func:`verify_library`'s job)."""
    root = Path(path)
    recover_output(root)
    return _parse_manifest(_read_manifest_bytes(root), root / MANIFEST_NAME)


def _check_manifest_hash(root: Path, data: bytes) -> None:
    sidecar = root / MANIFEST_HASH_NAME
    try:
        line = sidecar.read_text(encoding="ascii")
    except FileNotFoundError as exc:
        raise LibraryIntegrityError(f"{sidecar}: missing; cannot verify {MANIFEST_NAME}; {_REBUILD}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise LibraryIntegrityError(f"{sidecar}: cannot be read ({exc}); {_REBUILD}") from exc
    fields = line.split()
    if len(fields) != 2 or fields[1] != MANIFEST_NAME or not _SHA256_RE.fullmatch(fields[0]):
        raise LibraryIntegrityError(
            f"{sidecar}: expected one line '<sha256>  {MANIFEST_NAME}', got {line[:120]!r}; {_REBUILD}"
        )
    actual = _sha256(data)
    if actual != fields[0]:
        raise LibraryIntegrityError(
            f"{root / MANIFEST_NAME}: sha256 {actual} does not match {fields[0]} recorded in "
            f"{MANIFEST_HASH_NAME}; the manifest was edited, damaged or truncated after writing; "
            f"{_REBUILD}"
        )


def _check_file(root: Path, rel: str, digest: str, size: int) -> bytes:
    """Return the bytes of a listed file after checking its type, size and sha256 (the
    returned bytes are the very bytes that were hashed)."""
    file = root / rel
    try:
        st = os.lstat(file)
    except FileNotFoundError as exc:
        raise LibraryIntegrityError(f"{file}: listed in the manifest but missing; {_REBUILD}") from exc
    if not os.path.isfile(file) or os.path.islink(file):
        raise LibraryIntegrityError(f"{file}: not a regular file (symlink or directory); {_REBUILD}")
    for parent in PurePosixPath(rel).parents:
        if str(parent) != "." and (root / parent).is_symlink():
            raise LibraryIntegrityError(f"{file}: {root / parent} is a symlink; {_REBUILD}")
    if st.st_size != size:
        raise LibraryIntegrityError(_size_message(file, st.st_size, size))
    data = file.read_bytes()
    if len(data) != size:
        raise LibraryIntegrityError(_size_message(file, len(data), size))
    actual = _sha256(data)
    if actual != digest:
        raise LibraryIntegrityError(
            f"{file}: sha256 {actual} does not match {digest} in the manifest; the file was "
            f"modified or damaged after writing; {_REBUILD}"
        )
    return data


def _size_message(file: Path, actual: int, expected: int) -> str:
    what = "truncated" if actual < expected else "longer than written"
    return (
        f"{file}: {actual} bytes, expected {expected} ({what}); the file was damaged or "
        f"modified after writing; {_REBUILD}"
    )


def _walk_files(root: Path) -> Iterator[str]:
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        for name in filenames + [d for d in dirnames if (Path(dirpath) / d).is_symlink()]:
            yield (rel_dir / name).as_posix()


def verify_library(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Check the manifest (sidecar hash, format, version, schema) and the size and sha256 of
    every listed file, and that no file is missing or unlisted; return the manifest."""
    root = Path(path)
    recover_output(root)
    data = _read_manifest_bytes(root)
    _check_manifest_hash(root, data)
    manifest = _parse_manifest(data, root / MANIFEST_NAME)
    for rel, digest in manifest["files"].items():
        _check_file(root, rel, digest, manifest["sizes"][rel])
    listed = set(manifest["files"]) | {MANIFEST_NAME, MANIFEST_HASH_NAME}
    unlisted = sorted(set(_walk_files(root)) - listed)
    if unlisted:
        raise LibraryIntegrityError(
            f"{root}: files not listed in the manifest: {unlisted}; something was added after "
            f"writing (remove them or {_REBUILD})"
        )
    return manifest


def _param_diff(expected: object, actual: object, prefix: str = "") -> list[str]:
    if isinstance(expected, dict) and isinstance(actual, dict):
        out: list[str] = []
        for key in sorted(set(expected) | set(actual), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in expected or key not in actual:
                out.append(name)
            else:
                out.extend(_param_diff(expected[key], actual[key], name))
        return out
    return [] if expected == actual else [prefix or "<params>"]


def _check_params(manifest: dict[str, Any], expected_params: dict[str, Any], manifest_path: Path) -> None:
    # Compare in JSON form: the manifest went through JSON (tuples are lists there).
    try:
        wanted = json.loads(json.dumps(expected_params, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise LibraryParamsError(
            f"expected_params is not plain JSON ({exc}); pass e.g. TopsParams().to_dict()"
        ) from exc
    differing = _param_diff(wanted, manifest["params"])
    if differing:
        details = "; ".join(
            f"{k}: library {_lookup(manifest['params'], k)!r}, expected {_lookup(wanted, k)!r}" for k in differing[:10]
        )
        raise LibraryParamsError(
            f"{manifest_path}: library parameters differ from the expected ones in "
            f"{differing} ({details}); {_REBUILD} with these parameters or use matching ones"
        )


def _lookup(params: object, dotted: str) -> object:
    value = params
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return "<absent>"
        value = value[part]
    return value


def load_library(
    path: str | os.PathLike[str], *, expected_params: dict[str, Any] | None = None
) -> tuple[dict[str, Any], dict[ModelKey, BaseEstimator]]:
    """Verify the library at ``path`` and load its models; return ``(manifest, models)``.

    Raises :class:`LibraryParamsError` (listing the differing keys) if ``expected_params`` is
    given and differs from ``manifest['params']``, and :class:`UntrustedModelError` for a model
    file holding any type outside :data:`TRUSTED_TYPES` (such a file is never loaded).
    """
    root = Path(path)
    manifest = verify_library(root)
    if expected_params is not None:
        _check_params(manifest, expected_params, root / MANIFEST_NAME)
    models: dict[ModelKey, BaseEstimator] = {}
    for key_s, entry in sorted(manifest["models"].items()):
        group, n = _MODEL_KEY_RE.fullmatch(key_s).groups()  # type: ignore[union-attr]
        file = root / entry["file"]
        # Read once; hash, audit and load these very bytes.
        data = _check_file(root, entry["file"], entry["sha256"], manifest["sizes"][entry["file"]])
        audit(data, str(file))
        try:
            model = skops.io.loads(data, trusted=list(TRUSTED_TYPES))
        except UntrustedTypesFoundException as exc:
            raise UntrustedModelError(f"{file}: skops refused untrusted types ({exc}); {_REBUILD}") from exc
        except Exception as exc:
            raise LibraryFormatError(
                f"{file}: cannot be loaded with scikit-learn {sklearn.__version__} / skops "
                f"{skops.__version__} (written with {manifest['software']}): {exc!r}; {_REBUILD} "
                "with this installation"
            ) from exc
        if not isinstance(model, BaseEstimator):
            raise LibraryFormatError(
                f"{file}: holds a {type(model).__name__}, expected a scikit-learn estimator; {_REBUILD}"
            )
        models[(group, int(n))] = model
    return manifest, models
