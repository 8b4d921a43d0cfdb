"""The skops model files of a library: one canonical, audited file per (group, n_slices) model.

Models are stored with :mod:`skops.io` (never pickle) as :func:`canonical_dump` bytes, which
depend on the model alone.  A file is loaded only if *every* node of its schema is of a type in
:data:`TRUSTED_TYPES`, an explicit, minimal list (skops's own default trust list, which admits
every scikit-learn estimator, is not relied on), and uses one of the plain skops loaders in
:data:`TRUSTED_LOADERS` (no function, method or ``__reduce__`` nodes).  The same :func:`audit`
runs when a library is written, so an unloadable library is never produced.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import sklearn
import skops
import skops.io
from sklearn.base import BaseEstimator
from skops.io.exceptions import UntrustedTypesFoundException

from thor._files import check_zip
from thor.errors import LibraryFormatError, LibraryIntegrityError, UntrustedModelError
from thor.groups import GROUPS
from thor.library.format.files import REBUILD, stable_zip

__all__ = [
    "ModelKey",
    "MODEL_KEY_RE",
    "TRUSTED_TYPES",
    "TRUSTED_LOADERS",
    "MAX_SCHEMA_BYTES",
    "model_file_name",
    "key_str",
    "check_key",
    "dump_types",
    "audit",
    "canonical_dump",
    "load_model",
]

#: A model's key: (group, n_slices), e.g. ``("front", 3)``.
ModelKey = tuple[str, int]
#: A model key as the manifest's model table spells it (:func:`key_str`), e.g. ``"front/3"``.
MODEL_KEY_RE = re.compile(r"(front|side|top)/([1-9][0-9]*)")

#: Every type a library model file may contain, by skops's fully-qualified name (defining
#: module + qualified name): exactly the types skops dumps of thor's SVM and MLP pipelines hold.
#: ``tests/test_library_format.py`` re-derives the set and requires it to equal this tuple (how
#: it was derived: docs/decisions.md, "How TRUSTED_TYPES was derived").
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

#: The largest ``schema.json`` of a skops model file (bytes, declared uncompressed size);
#: the models thor writes have schemas of a few kB.
MAX_SCHEMA_BYTES = 16 * 2**20


def model_file_name(key: ModelKey) -> str:
    """Relative path of a model's file inside the library, e.g. ``models/front_03.skops``."""
    group, n = check_key(key, "model key")
    return f"models/{group}_{n:02d}.skops"


def key_str(key: ModelKey) -> str:
    """A model key as the manifest's model table spells it, e.g. ``"front/3"``."""
    return f"{key[0]}/{key[1]}"


def check_key(key: object, where: str) -> ModelKey:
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


def dump_types(data: bytes, where: str) -> tuple[set[str], set[str]]:
    """The fully-qualified types and the loaders of every node in a skops dump's schema.

    Only the zip directory and ``schema.json`` are read (plain JSON): nothing is imported or
    constructed.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            # Declared sizes first: zipfile never inflates a member past its declared size.
            check_zip(archive, len(data), f"{where} ({REBUILD})", error=LibraryIntegrityError)
            declared = archive.getinfo("schema.json").file_size
            if declared > MAX_SCHEMA_BYTES:
                raise LibraryIntegrityError(
                    f"{where}: schema.json declares {declared} bytes, more than the {MAX_SCHEMA_BYTES} "
                    f"a thor model's schema may have; {REBUILD}"
                )
            schema = json.loads(archive.read("schema.json"))
    except RecursionError:
        raise LibraryIntegrityError(f"{where}: schema.json is nested too deeply; {REBUILD}") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as exc:
        raise LibraryIntegrityError(f"{where}: not a readable skops file ({exc}); {REBUILD}") from exc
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
            f"({len(TRUSTED_TYPES)} types) may be loaded.  The file was not loaded; {REBUILD} "
            "with the supported SVM/MLP classifiers"
        )


def canonical_dump(model: BaseEstimator) -> bytes:
    """The skops file of ``model``, as bytes that depend on the model alone.

    Schema ids are renumbered 1, 2, ... in order of first appearance in ``schema.json`` (array
    members renamed to match), every member is dated at the zip epoch, and the model is dumped
    from an in-memory pickle copy, so that which nodes skops records as shared does not depend
    on where the model was fitted (in this process or a worker).  Two fits of one model on the
    same data, and a model and its pickle round trip, give the same bytes.  Why each step:
    docs/decisions.md, "Canonical model files".  Nothing is pickled to disk."""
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
    return stable_zip([head, *sorted(arrays)])


def load_model(data: bytes, file: Path, written_with: object) -> BaseEstimator:
    """The estimator in a model file's ``data`` (bytes already checked against the manifest).

    ``data`` is audited first (:class:`UntrustedModelError` for any type outside
    :data:`TRUSTED_TYPES`: such a file is never loaded); a file skops cannot load, or that holds
    no scikit-learn estimator, raises :class:`LibraryFormatError`.  ``file`` and
    ``written_with`` (the manifest's ``"software"``) only go into the messages.
    """
    audit(data, str(file))
    try:
        model = skops.io.loads(data, trusted=list(TRUSTED_TYPES))
    except UntrustedTypesFoundException as exc:
        raise UntrustedModelError(f"{file}: skops refused untrusted types ({exc}); {REBUILD}") from exc
    except Exception as exc:
        raise LibraryFormatError(
            f"{file}: cannot be loaded with scikit-learn {sklearn.__version__} / skops "
            f"{skops.__version__} (written with {written_with}): {exc!r}; {REBUILD} "
            "with this installation"
        ) from exc
    if not isinstance(model, BaseEstimator):
        raise LibraryFormatError(
            f"{file}: holds a {type(model).__name__}, expected a scikit-learn estimator; {REBUILD}"
        )
    return model
