"""The public API: every exported name resolves, and importing stays cheap.

``thor``, ``thor.synthetic``, ``thor.library`` and ``thor.evaluation`` load their names
lazily; these tests hold them to it in a fresh interpreter, where nothing else has
imported the heavy modules yet.
"""

from __future__ import annotations

import importlib
import json
import re
import subprocess
import sys

import pytest

PACKAGES = [
    "thor",
    "thor.synthetic",
    "thor.library",
    "thor.evaluation",
    "thor.datasets",
    "thor.errors",
    "thor.recognize",
    "thor.parallel",
]
HEAVY = ["sklearn", "open3d", "trimesh", "matplotlib"]


def _imported_after(code: str) -> list[str]:
    """The heavy top-level modules imported by ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_resolves(package: str) -> None:
    mod = importlib.import_module(package)
    names = list(mod.__all__)
    assert names == sorted(set(names), key=names.index), f"{package}.__all__ repeats a name"
    for name in names:
        assert getattr(mod, name) is not None, f"{package}.{name}"
    assert set(names) <= set(dir(mod))


@pytest.mark.parametrize("package", PACKAGES)
def test_unknown_attribute_is_an_attribute_error(package: str) -> None:
    mod = importlib.import_module(package)
    with pytest.raises(AttributeError, match="no_such_name"):
        mod.no_such_name  # noqa: B018


def test_import_thor_and_its_subpackages_is_cheap() -> None:
    code = "import thor, thor.synthetic, thor.library, thor.evaluation, thor.datasets, thor.parallel"
    assert _imported_after(code) == []


def test_recognition_names_do_not_import_the_renderer() -> None:
    heavy = _imported_after("from thor import Library, Recognizer, RecognizerParams, open_dataset, evaluate_dataset")
    assert "open3d" not in heavy and "trimesh" not in heavy and "matplotlib" not in heavy


def test_the_view_groups_import_only_numpy() -> None:
    assert _imported_after("import thor.groups") == []


@pytest.mark.parametrize(
    ("old_name", "new_name"), [("thor.reference", "thor.testing.oracles"), ("thor.cluster", "thor.parallel.cluster")]
)
def test_an_old_path_warns_and_works(monkeypatch: pytest.MonkeyPatch, old_name: str, new_name: str) -> None:
    new = importlib.import_module(new_name)
    monkeypatch.delitem(sys.modules, old_name, raising=False)
    with pytest.warns(DeprecationWarning, match=re.escape(new_name)):
        old = importlib.import_module(old_name)
    assert old.__all__ == new.__all__
    assert all(getattr(old, name) is getattr(new, name) for name in new.__all__)


def test_lazy_names_are_the_defining_objects() -> None:
    import thor
    from thor.library.load import Library
    from thor.recognize import Recognizer

    assert thor.Library is Library and thor.Recognizer is Recognizer
    assert thor.errors.ThorValueError.__mro__[1].__name__ == "ThorError"
