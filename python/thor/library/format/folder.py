"""A whole library folder: :func:`write_library` writes one atomically, :func:`load_library`
loads one verified.

:func:`write_library` builds the folder in a locked staging sibling, fsyncs it, and renames it
into place (replacing a library through :class:`thor._io.StagedOutput`'s journaled swap, and
only ever a thor library), so a crash never leaves a partial library at the target path, nor
no library at all: the next open or write (:func:`thor._io.recover_output`, run by
:func:`~thor.library.format.manifest.read_manifest`,
:func:`~thor.library.format.manifest.verify_library` and :func:`write_library`) finishes an
interrupted replacement and deletes the staging folders of dead writers.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from thor._io import StagedOutput, recover_output, write_new_file
from thor.errors import LibraryExistsError, LibraryFormatError
from thor.library.format.arrays import array_files
from thor.library.format.files import MANIFEST_NAME, check_file, sha256
from thor.library.format.manifest import (
    FORMAT_NAME,
    check_builder_manifest,
    check_params,
    expected_keys,
    is_thor_library,
    verify_library,
    write_manifest,
)
from thor.library.format.models import (
    MODEL_KEY_RE,
    ModelKey,
    audit,
    canonical_dump,
    check_key,
    key_str,
    load_model,
    model_file_name,
)

__all__ = ["write_library", "load_library"]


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
    check_builder_manifest(manifest, where)
    keys = _checked_keys(manifest, models, where)
    blobs = array_files(arrays or {}, where)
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
        _write_files(staged.path, manifest, models, keys, blobs, where)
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


def _checked_keys(manifest: Mapping[str, Any], models: Mapping[ModelKey, BaseEstimator], where: str) -> list[ModelKey]:
    """The keys of ``models``, checked to be exactly the manifest's table of estimators."""
    keys = [check_key(k, f"{where}: model key") for k in models]
    expected = expected_keys(manifest)
    if sorted(keys) != sorted(expected):
        raise LibraryFormatError(
            f"{where}: models {sorted(key_str(k) for k in keys)} do not match groups "
            f"{manifest['groups']} x n_slices 1..{manifest['n_slices']} "
            f"(missing {sorted(key_str(k) for k in set(expected) - set(keys))}, unexpected "
            f"{sorted(key_str(k) for k in set(keys) - set(expected))})"
        )
    for key, model in models.items():
        if not isinstance(model, BaseEstimator):
            raise LibraryFormatError(
                f"{where}: model {key_str(key)} is a {type(model).__name__}, expected a scikit-learn estimator"
            )
    return keys


def _write_files(
    tmp: Path,
    manifest: Mapping[str, Any],
    models: Mapping[ModelKey, BaseEstimator],
    keys: list[ModelKey],
    blobs: Mapping[str, bytes],
    where: str,
) -> None:
    """Write every model file (dumped and audited), array file and the manifest into ``tmp``."""
    files: dict[str, str] = {}
    sizes: dict[str, int] = {}
    table: dict[str, dict[str, str]] = {}
    for key in sorted(keys):
        rel = model_file_name(key)
        data = canonical_dump(models[key])
        audit(data, f"{where}: model {key_str(key)} ({type(models[key]).__name__})")
        write_new_file(tmp / rel, data)
        files[rel] = sha256(data)
        sizes[rel] = len(data)
        table[key_str(key)] = {"file": rel, "sha256": files[rel]}
    for rel, data in sorted(blobs.items()):
        write_new_file(tmp / rel, data)
        files[rel] = sha256(data)
        sizes[rel] = len(data)
    write_manifest(tmp, manifest, table, files, sizes, where)


def _replace_veto(target: Path) -> str | None:
    """Why ``target`` may not be replaced by a library (checked under the swap lock), or None."""
    return None if is_thor_library(target) else "is no longer a thor library"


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
        check_params(manifest, expected_params, root / MANIFEST_NAME)
    models: dict[ModelKey, BaseEstimator] = {}
    for key_s, entry in sorted(manifest["models"].items()):
        group, n = MODEL_KEY_RE.fullmatch(key_s).groups()  # type: ignore[union-attr]
        # Read once; hash, audit and load these very bytes.
        data = check_file(root, entry["file"], entry["sha256"], manifest["sizes"][entry["file"]])
        models[(group, int(n))] = load_model(data, root / entry["file"], manifest["software"])
    return manifest, models
